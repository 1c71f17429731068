"""Process supervisor: run a graph of ROS 2 nodes and plain processes from one YAML file (``wiros launch``).

    from wiros.launch import load_config, Supervisor, forward_signals
    cfg = load_config("wiros/config/launch_demo.yaml")
    with Supervisor(cfg, run_dir="out/run") as sup, forward_signals(sup):
        sup.run(duration_s=60)

See :mod:`wiros.launch.config` for the YAML schema and :mod:`wiros.launch.supervisor` for start/stop semantics.
"""

from wiros.launch.config import LaunchConfig, NodeSpec, ProcessSpec, Readiness, Respawn, load_config, parse_config
from wiros.launch.errors import LaunchConfigError, LaunchError, ProcessFailed, ReadinessTimeout
from wiros.launch.supervisor import (ChildState, Supervisor, alive, build_command, descendants, forward_signals,
                                     ros_environment, udp_port_bound)

__all__ = ["ChildState", "LaunchConfig", "LaunchConfigError", "LaunchError", "NodeSpec", "ProcessFailed",
           "ProcessSpec", "Readiness", "ReadinessTimeout", "Respawn", "Supervisor", "alive", "build_command",
           "descendants", "forward_signals", "load_config", "parse_config", "ros_environment", "udp_port_bound"]
