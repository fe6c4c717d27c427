# A convoy built to show where sharing zone knowledge pays (docs/results.md).
name: convoy4-cov0.3-0.5s
description: '4 robots escort 4 targets down one lane through a sensing zone: the first attacked warns
  the others (docs/results.md, collaboration)'
dt: 0.1
steps: 700
seed: 0
bounds:
  x: [-8.5, 4.0]
  y: [-3.0, 3.0]
u_max: 0.5
robots:
- id: 0
  start: [-1.8, -0.5]
- id: 1
  start: [-3.3, 0.5]
- id: 2
  start: [-4.8, -0.5]
- id: 3
  start: [-6.3, 0.5]
targets:
- id: 0
  start: [-1.5, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
- id: 1
  start: [-3.0, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
- id: 2
  start: [-4.5, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
- id: 3
  start: [-6.0, 0.0]
  velocity: [0.1, 0.0]
  motion: linear
assignment:
- [1, 0, 0, 0]
- [0, 1, 0, 0]
- [0, 0, 1, 0]
- [0, 0, 0, 1]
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
  - mean: [0.0, 0.0]
    cov: [0.3, 0.3]
    clearance: 0.1
  comm: []
attack: {period: 0.5, recover_eps: 0.1}
faults: []
