# The three nodes and a ROS 2 echo of the estimated state, on one bridge network (DDS
# discovery by multicast works between containers on it). From the repository root:
#   docker compose -f docker/compose.yaml up --build
# `docker compose stop` sends SIGTERM, which every node handles as Ctrl-C: it writes its JSON
# report and closes its DDS participant, well inside the grace period below.
services:
  camera_sim:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: cartpole
    command: ["node", "camera-sim", "--width", "600", "--height", "400"]
    stop_signal: SIGTERM
    stop_grace_period: 15s
    environment:
      ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}"
  estimator:
    image: cartpole
    depends_on: [camera_sim]
    command: ["node", "estimator", "--image-reliability", "reliable"]
    stop_signal: SIGTERM
    stop_grace_period: 15s
    environment:
      ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}"
  controller:
    image: cartpole
    depends_on: [camera_sim]
    command: ["node", "controller"]
    stop_signal: SIGTERM
    stop_grace_period: 15s
    environment:
      ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}"
  echo:
    build:
      context: ..
      dockerfile: docker/ros.Dockerfile
    image: cartpole-ros
    command: ["ros2", "topic", "echo", "/cartpole/estimated_state"]
    environment:
      ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}"
