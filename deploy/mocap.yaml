# Motion capture for `rtt gateway --mocap deploy/mocap.yaml` (hardware/mocap.py).
# Every key is checked; an unknown one, a body named twice, or a drone the gateway does
# not fly is refused with one line before anything connects.
type: vicon              # motioncapture's: vicon, optitrack, qualisys, vrpn, nokov, mock
hostname: 192.168.1.5    # the mocap server
options: {}              # other motioncapture settings, e.g. {interface_ip: 192.168.1.2}
drones:                  # robot id → rigid body name (as the mocap software calls it)
  0: cf0
  1: cf1
targets: [target0, target1, target2, target3]   # one body per scenario target, in order
pose: false              # true: extpose with the body's orientation (its axes = the drone's)
hold_after_s: 0.2        # a flying drone's body missing this long: it holds its setpoint
land_after_s: 0.5        # … this long: it lands (on its drifting dead-reckoned estimate)
