# The paper's Fig. 6-7 setting and its collaborative-vs-individual comparison: three
# sensing and two communication danger zones, dt 0.2.
name: mixed
description: "paper Fig. 6-7 and collaborative vs individual: three sensing + two comm zones, dt 0.2"
dt: 0.2
steps: 300
seed: 0
bounds: {x: [-4.0, 4.0], y: [-4.0, 4.0]}
u_max: 0.5
robots:
  - {id: 0, start: [-3.3, -1.2]}
  - {id: 1, start: [-3.3, 1.2]}
targets:
  - {id: 0, start: [-2.5, -0.7], velocity: [0.1, 0.0], motion: linear}
  - {id: 1, start: [-2.5, 0.7], velocity: [0.1, 0.0], motion: linear}
assignment: [[1, 1], [1, 1]]
sensor: {range: {peak: 15.0, shape: 0.2}, bearing: {peak: 15.0, shape: 0.2}}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.05, trace: 10.0, sensing_slack: 100.0, comm_slack: 100.0}
  eps_sensing: 0.05
  eps_comm: 0.05
  eps_comm_single: 0.05
zones:
  sensing:
    - {mean: [2.2, 1.0], cov: [0.2, 0.2], clearance: 0.1}
    - {mean: [-2.5, -2.0], cov: [0.4, 0.4], clearance: 0.1}
    - {mean: [0.5, 1.5], cov: [0.3, 0.3], clearance: 0.1}
  comm:
    - {mean: [-0.5, 0.0], cov: [0.5, 0.5], ratio: 0.1}
    - {mean: [2.5, -0.2], cov: [0.3, 0.3], ratio: 0.1}
attack: {period: 1.0, recover_eps: 0.15}
faults: []
