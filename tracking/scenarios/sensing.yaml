# The paper's Fig. 2-3 setting: one sensing danger zone on the way to two targets.
name: sensing
description: "paper Fig. 2-3: two robots, two targets, one sensing zone between the robots and the targets' path"
dt: 0.1
steps: 300
seed: 0
bounds: {x: [-2.2, 2.2], y: [-2.2, 2.2]}
u_max: 1.0
robots:
  - {id: 0, start: [-2.0, 0.6]}
  - {id: 1, start: [-2.0, -0.6]}
targets:
  - {id: 0, start: [-1.0, 0.4], velocity: [0.1, 0.0], motion: linear}
  - {id: 1, start: [-1.0, -0.4], velocity: [0.1, 0.0], motion: linear}
assignment: [[1, 1], [1, 1]]
sensor: {range: {peak: 15.0, shape: 0.2}, bearing: {peak: 15.0, shape: 0.2}}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.05, trace: 10.0, sensing_slack: 100.0, comm_slack: 100.0}
  eps_sensing: 0.1
  eps_comm: 0.2
  eps_comm_single: 0.05
zones:
  sensing:
    - {mean: [0.1, 0.0], cov: [0.3, 0.3], clearance: 0.1}
  comm: []
attack: {period: 1.0, recover_eps: 0.3}
faults: []
