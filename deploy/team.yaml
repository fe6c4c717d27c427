# A team run over several machines: `rtt launch deploy/team.yaml --host NAME` on each.
# Every field is checked before anything starts (see rtt/team.py); paths are relative to
# this file.
team: two-laptop demo
run: lab-demo-1          # run id: every process of the run uses it (keys rtt/<run>/...)
scenario: sensing        # a shipped scenario name, or a path to a scenario YAML file
clock: wall              # wall: real time at dt (a real team); sim: lockstep (repeatable)
method: resilient
seed: 0                  # omit for the scenario's seed
# steps: 300             # omit for the scenario's length
lease_ms: 500            # a peer silent this long is gone (zenoh's default is 10 s)
topology: mesh           # mesh: every process dials every other one (no scouting);
                         # router: a router host besides, through which sessions not
                         # in this file (monitors, gateways, tools) find the team; the
                         # team's processes still dial each other (deploy/README.md)
# zenoh: configs/base.json5   # optional zenoh config every generated one is laid over
# security: TLS with mutual authentication + per-identity access control. A team on
# several machines (this one) gets it by default, with certs/ca.pem and certs/<member>.pem,
# .key beside this file: make them with `deploy/make-certs.sh deploy/certs world=… robot0=…`
# (`rtt launch` prints the exact line). `security: none` says plain TCP instead.
# security:
#   ca: certs/ca.pem         # the team's CA certificate
#   certs: certs/            # <member>.pem and <member>.key for world, robot<i>, router
#   verify_name: true        # certificates name the host's address (a subjectAltName)
hosts:
  # Each host runs its processes on consecutive ports from `port` (default 7447), in the
  # order router, world, robots. `address` is where the others reach it.
  laptop-a:
    address: 192.168.1.10
    world: true
    robots: [0]
  laptop-b:
    address: 192.168.1.11
    robots: [1]
  # A host may have a second network for the world's links (world_address): in
  # simulation the world is physics and referee, not radio, so a dead team radio does not
  # cut a robot's truth and ticks, as motion capture keeps working in a lab.
  #   robot-pi-2:
  #     address: 10.0.0.12          # team radio network
  #     world_address: 192.168.1.12 # wired network to the world host
  #     robots: [2]
