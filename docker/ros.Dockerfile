# ROS 2 Jazzy with cartpole_msgs built by colcon: `ros2 topic echo /cartpole/estimated_state`
# and the other ros2 tools work against our nodes. Build from the repository root:
#   docker build -f docker/ros.Dockerfile -t cartpole-ros .

FROM ros:jazzy-ros-base
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
WORKDIR /ws
COPY msgs ./src/cartpole_msgs
RUN source /opt/ros/jazzy/setup.bash \
    && colcon build --merge-install --cmake-args -DBUILD_TESTING=OFF \
    && rm -rf build log
COPY docker/ros_entrypoint.sh /cartpole_entrypoint.sh
ENTRYPOINT ["/cartpole_entrypoint.sh"]
CMD ["ros2", "topic", "echo", "/cartpole/estimated_state"]
