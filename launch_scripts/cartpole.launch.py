"""ROS 2 launch file for the three cartpole nodes (camera_sim, estimator, controller), driven
the ROS way: namespace and topic remaps with `--ros-args -r`, settings with `-p` and an optional
`--params-file` (rcl's YAML format; `/**:` or `/<ns>/<node>:` then `ros__parameters:`).

    ros2 launch launch_scripts/cartpole.launch.py
    ros2 launch launch_scripts/cartpole.launch.py namespace:=/rig2 width:=128 height:=128 rate:=30.0
    ros2 launch launch_scripts/cartpole.launch.py use_sim:=false image_topic:=/camera/image_raw params_file:=rig.yaml

`cartpole_bin` is the path of the cartpole binary (default: `cartpole` on PATH). With
`use_sim:=false` no simulator starts: `image_topic` is remapped onto the estimator's
`image_raw`, and your actuator driver publishes the applied actions on
<namespace>/applied_action. Parameters given here win over the params file (rcl's order).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression

ARGS = {
    "cartpole_bin": ("cartpole", "path of the cartpole binary"),
    "namespace": ("/cartpole", "namespace of the three nodes and their topics"),
    "width": ("600", "simulated image width [px]"),
    "height": ("400", "simulated image height [px]"),
    "rate": ("30.0", "frames and control steps per second"),
    "use_sim": ("true", "start the camera-sim node"),
    "image_topic": ("image_raw", "images the estimator reads (relative names resolve in the namespace)"),
    "image_reliability": ("reliable", "estimator image QoS: reliable or best-effort"),
    "params_file": ("", "an rcl parameters file for the nodes (empty: none)"),
}


def generate_launch_description():
    arg = LaunchConfiguration
    params_file = PythonExpression(["'--params-file=' + '", arg("params_file"), "' if '", arg("params_file"), "' else ''"])

    def node(name, command, *ros_args, **kw):
        # Our binary reads `--params-file=FILE` as rcl's `--params-file FILE`.
        return ExecuteProcess(
            name=name,
            cmd=[arg("cartpole_bin"), "node", command, "--ros-args", "-r", ["__ns:=", arg("namespace")],
                 params_file, *ros_args],
            output="screen",
            **kw,
        )

    sim = node("camera_sim", "camera-sim",
               "-p", ["width:=", arg("width")], "-p", ["height:=", arg("height")], "-p", ["rate:=", arg("rate")],
               condition=IfCondition(arg("use_sim")))
    estimator = node("estimator", "estimator",
                     "-r", ["image_raw:=", arg("image_topic")],
                     "-p", ["image_reliability:=", arg("image_reliability")])
    controller = node("controller", "controller")
    declared = [DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in ARGS.items()]
    return LaunchDescription(declared + [sim, estimator, controller])
