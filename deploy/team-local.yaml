# The multi-host workflow on one machine: two "hosts" on loopback, each started in its own
# terminal, as each laptop of deploy/team.yaml would be:
#   rtt launch deploy/team-local.yaml --host laptop-a    # the world and robot 0
#   rtt launch deploy/team-local.yaml --host laptop-b    # robot 1
# The first waits for the second (its world's start-up barrier); each writes to
# runs/<run>-<host>, and laptop-a's holds the run's metrics.json. To move to real
# machines, change each `address` to that machine's (deploy/README.md).
team: two hosts on one machine
run: local-demo-1
scenario: sensing
clock: wall
method: resilient
seed: 0
steps: 100
lease_ms: 500
topology: mesh
hosts:
  laptop-a:
    address: 127.0.0.1
    port: 7447           # world 7447, robot 0 7448
    world: true
    robots: [0]
  laptop-b:
    address: 127.0.0.1
    port: 7457           # robot 1 7457 (a range apart from laptop-a's)
    robots: [1]
