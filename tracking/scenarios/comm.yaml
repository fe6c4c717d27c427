# One communication danger zone; each robot tracks its own target (the authors' config,
# a one-zone companion to the paper's Fig. 4-5).
name: comm
description: "one comm zone, each robot tracking its own target (authors' config, no paper figure)"
dt: 0.1
steps: 300
seed: 0
bounds: {x: [-2.2, 2.2], y: [-2.2, 2.2]}
u_max: 0.5
robots:
  - {id: 0, start: [-2.0, 0.6]}
  - {id: 1, start: [-2.0, -0.6]}
targets:
  - {id: 0, start: [-1.0, 0.4], velocity: [0.1, 0.0], motion: linear}
  - {id: 1, start: [-1.0, -0.4], velocity: [0.1, 0.0], motion: linear}
assignment: [[1, 0], [0, 1]]
sensor: {range: {peak: 15.0, shape: 0.2}, bearing: {peak: 15.0, shape: 0.2}}
estimator: {Q: 0.05, P0: 0.2}
planner:
  weights: {control: 0.05, trace: 10.0, sensing_slack: 100.0, comm_slack: 100.0}
  eps_sensing: 0.05
  eps_comm: 0.1
  eps_comm_single: 0.05
zones:
  sensing: []
  comm:
    - {mean: [0.1, 0.0], cov: [0.3, 0.3], ratio: 0.1}
attack: {period: 1.0, recover_eps: 0.2}
faults: []
