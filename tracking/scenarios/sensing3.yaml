# Three sensing zones on a larger field (the authors' config; not one of the paper's figures).
name: sensing3
description: "three sensing zones on a 10 m field, dt 0.2 (authors' config, no paper figure)"
dt: 0.2
steps: 300
seed: 0
bounds: {x: [-5.0, 5.0], y: [-5.0, 5.0]}
u_max: 1.0
robots:
  - {id: 0, start: [-2.5, -0.5]}
  - {id: 1, start: [-2.5, 0.5]}
targets:
  - {id: 0, start: [-1.0, -0.8], velocity: [0.1, 0.0], motion: linear}
  - {id: 1, start: [-1.0, 0.2], velocity: [0.1, 0.0], motion: linear}
assignment: [[1, 1], [1, 1]]
sensor: {range: {peak: 15.0, shape: 0.2}, bearing: {peak: 15.0, shape: 0.2}}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.01, trace: 5.0, sensing_slack: 10.0, comm_slack: 10.0}
  eps_sensing: 0.05
  eps_comm: 0.2
  eps_comm_single: 0.05
zones:
  sensing:
    - {mean: [0.0, -0.3], cov: [0.7, 0.7], clearance: 0.1}
    - {mean: [-3.0, -2.0], cov: [0.5, 0.5], clearance: 0.1}
    - {mean: [3.0, 1.5], cov: [0.5, 0.5], clearance: 0.1}
  comm: []
attack: {period: 0.4, recover_eps: 0.2}
faults: []
