# VIBR-ROS on the official ROS 2 Jazzy image: ROS from apt, the rest of the Python stack
# from the same pinned list as ros_ws/setup (ros_ws/requirements.txt, minus its ROS wheels
# section, under ros_ws/constraints.txt), and the workspace built with plain colcon.
#
#   docker build -f docker/Dockerfile -t vibr-ros .
#   docker run --rm -it --network host vibr-ros ros2 run vibr_learner train
FROM ros:jazzy-ros-base

ENV DEBIAN_FRONTEND=noninteractive \
    MUJOCO_GL=egl \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1

# Headless EGL rendering (Mesa llvmpipe) and the venv module.
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip libegl1 libopengl0 libgl1-mesa-dri libglib2.0-0 \
        ros-jazzy-diagnostic-msgs ros-jazzy-sensor-msgs ros-jazzy-std-msgs \
    && rm -rf /var/lib/apt/lists/*

# The venv sees the apt ROS packages (system site packages) and adds the pinned stack.
# numpy stays the apt one: ROS Jazzy's message extensions are built against it.
COPY ros_ws/requirements.txt ros_ws/constraints.txt /opt/vibr/
RUN python3 -m venv --system-site-packages /opt/vibr/venv \
    && sed -e '/^# --- ROS 2 Jazzy from PyPI wheels/,/^# --- end of the ROS 2 wheels section/d' \
           -e '/^numpy==/d' -e '/^setuptools==/d' /opt/vibr/requirements.txt > /opt/vibr/requirements-image.txt \
    && sed -e '/^numpy==/d' -e '/^setuptools==/d' -e '/^ros-jazzy-/d' \
           /opt/vibr/constraints.txt > /opt/vibr/constraints-image.txt \
    && /opt/vibr/venv/bin/pip install -r /opt/vibr/requirements-image.txt -c /opt/vibr/constraints-image.txt
ENV PATH=/opt/vibr/venv/bin:$PATH

WORKDIR /opt/vibr/ws
COPY src ./src
RUN . /opt/ros/jazzy/setup.sh \
    && colcon build --cmake-args -DPython3_EXECUTABLE=/opt/vibr/venv/bin/python -DBUILD_TESTING=OFF

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "vibr_learner", "train"]
