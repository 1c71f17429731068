"""IoT device mapping from robot poses + robot-side bearings (ROS-free core; ``iot_mapping.node`` is the adapter).

:func:`iot_mapping.mapper.map_devices` -> :class:`iot_mapping.mapper.Device` rows; :mod:`iot_mapping.report` writes
the HTML report.
"""
