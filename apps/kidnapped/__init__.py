"""Kidnapped-robot localization from AP-side WiFi bearings (ROS-free core; ``kidnapped.node`` is the ROS adapter).

- :func:`kidnapped.solver.localize` (snapshot | track) -> :class:`kidnapped.solver.Fix`
- :func:`kidnapped.aps.load_aps` reads the APS YAML
- :class:`kidnapped.config.LocalizerConfig` holds the parameters (``wiros/config/localizer.yaml``)
"""
