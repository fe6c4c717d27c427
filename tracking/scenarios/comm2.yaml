# The paper's Fig. 4-5 setting: two communication danger zones, four targets split
# between two robots.
name: comm2
description: "paper Fig. 4-5: two robots, four targets split two each, two comm zones"
dt: 0.1
steps: 300
seed: 0
bounds: {x: [-2.2, 2.2], y: [-2.2, 2.2]}
u_max: 0.5
robots:
  - {id: 0, start: [-2.0, 0.8]}
  - {id: 1, start: [-2.0, -0.8]}
targets:
  - {id: 0, start: [-1.5, 0.6], velocity: [0.1, 0.0], motion: linear}
  - {id: 1, start: [-1.5, 0.3], velocity: [0.1, 0.0], motion: linear}
  - {id: 2, start: [-1.5, -0.3], velocity: [0.1, 0.0], motion: linear}
  - {id: 3, start: [-1.5, -0.6], velocity: [0.1, 0.0], motion: linear}
assignment:
  - [1, 1, 0, 0]
  - [0, 0, 1, 1]
sensor: {range: {peak: 15.0, shape: 0.2}, bearing: {peak: 15.0, shape: 0.2}}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.05, trace: 10.0, sensing_slack: 100.0, comm_slack: 100.0}
  eps_sensing: 0.05
  eps_comm: 0.1
  eps_comm_single: 0.1
zones:
  sensing: []
  comm:
    - {mean: [-0.3, 0.0], cov: [0.3, 0.3], ratio: 0.1}
    - {mean: [1.0, 0.2], cov: [0.2, 0.2], ratio: 0.1}
attack: {period: 1.0, recover_eps: 0.2}
faults: []
