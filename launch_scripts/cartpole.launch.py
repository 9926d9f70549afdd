"""ROS 2 launch file for the three cartpole nodes (camera_sim, estimator, controller).

    ros2 launch launch_scripts/cartpole.launch.py
    ros2 launch launch_scripts/cartpole.launch.py width:=128 height:=128 rate:=30.0
    ros2 launch launch_scripts/cartpole.launch.py use_sim:=false image_topic:=/camera/image_raw crop:=100,50,400,300

`cartpole_bin` is the path of the cartpole binary (default: `cartpole` on PATH). With
`use_sim:=false` no simulator starts: point `image_topic` at a real camera and publish the
applied actions on /cartpole/applied_action from your actuator driver.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression

ARGS = {
    "cartpole_bin": ("cartpole", "path of the cartpole binary"),
    "width": ("600", "simulated image width [px]"),
    "height": ("400", "simulated image height [px]"),
    "rate": ("30.0", "frames and control steps per second"),
    "use_sim": ("true", "start the camera-sim node"),
    "image_topic": ("/cartpole/image_raw", "images the estimator reads"),
    "crop": ("", "estimator region of interest X,Y,W,H (empty: whole image)"),
    "image_reliability": ("reliable", "estimator image QoS: reliable or best-effort"),
}


def generate_launch_description():
    arg = LaunchConfiguration
    crop_args = PythonExpression(["'--crop=' + '", arg("crop"), "' if '", arg("crop"), "' else ''"])
    sim = ExecuteProcess(
        name="camera_sim",
        cmd=[arg("cartpole_bin"), "node", "camera-sim", "--width", arg("width"),
             "--height", arg("height"), "--rate", arg("rate"), "--image-topic", arg("image_topic")],
        condition=IfCondition(arg("use_sim")),
        output="screen",
    )
    estimator = ExecuteProcess(
        name="estimator",
        cmd=[arg("cartpole_bin"), "node", "estimator", "--image-topic", arg("image_topic"),
             "--image-reliability", arg("image_reliability"), crop_args],
        output="screen",
    )
    controller = ExecuteProcess(
        name="controller",
        cmd=[arg("cartpole_bin"), "node", "controller"],
        output="screen",
    )
    declared = [DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in ARGS.items()]
    return LaunchDescription(declared + [sim, estimator, controller])
