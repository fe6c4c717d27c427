# A convoy built to show where sharing zone knowledge pays (docs/results.md).
name: convoy3-cov0.4-1s
description: '3 robots escort 3 targets down one lane through a sensing zone: the first attacked warns
  the others (docs/results.md, collaboration)'
dt: 0.1
steps: 400
seed: 0
bounds:
  x: [-4.5, 4.5]
  y: [-3.0, 3.0]
u_max: 0.5
robots:
- id: 0
  start: [-2.2, -0.8]
- id: 1
  start: [-3.0, 0.8]
- id: 2
  start: [-3.8, -0.8]
targets:
- id: 0
  start: [-1.2, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
- id: 1
  start: [-2.0, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
- id: 2
  start: [-2.8, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
assignment:
- [1, 0, 0]
- [0, 1, 0]
- [0, 0, 1]
sensor:
  range: {peak: 15.0, shape: 0.2}
  bearing: {peak: 15.0, shape: 0.2}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.05, trace: 10.0, sensing_slack: 100.0, comm_slack: 100.0}
  eps_sensing: 0.05
  eps_comm: 0.05
  eps_comm_single: 0.05
zones:
  sensing:
  - mean: [0.3, 0.0]
    cov: [0.4, 0.4]
    clearance: 0.1
  comm: []
attack: {period: 1.0, recover_eps: 0.15}
faults: []
