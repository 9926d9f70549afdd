#!/bin/bash
# Sources ROS 2 and the workspace holding cartpole_msgs, then runs the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"
