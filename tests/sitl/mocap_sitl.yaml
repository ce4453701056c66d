# The motion-capture config of a mocap SITL flight by hand (docs/sitl.md): the stand-in
# (`tiltx-mission mocap standin --config tests/sitl/mocap_sitl.yaml`) serves SIH's ground truth as
# this rigid body on 127.0.0.1:1510 (unicast), and `run ... --mocap-config tests/sitl/mocap_sitl.yaml`
# sends it to PX4 as external vision.
server_address: 127.0.0.1
local_address: 127.0.0.1
use_multicast: false
command_port: 1510
bodies:
  - {frame: U, name: TiltX_UAV, id: 1}
