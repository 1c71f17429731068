"""``wiros view``: a live map of the running stack in a web browser, served locally (no internet).

- :mod:`wiros.view.state` -- the view's state model: messages in, what the page draws out (ROS-free).
- :mod:`wiros.view.payloads` -- the layers' JSON payloads (tracks, markers by role, fixes, images) and encoding.
- :mod:`wiros.view.messages` -- message objects (rclpy or rosbags, by their field names) to plain records.
- :mod:`wiros.view.truth` -- the floor plan and the ground truth of a simulated scene.
- :mod:`wiros.view.server` -- the HTTP + WebSocket server (stdlib asyncio) and its page (``page.html``).
- :mod:`wiros.view.live` -- the ROS 2 source: an rclpy node that subscribes to what the graph publishes.
- :mod:`wiros.view.bag` -- the recorded source: a rosbag2 played into the state.
- :mod:`wiros.view.app` -- puts them together for ``wiros view`` and ``wiros demo --view``.

See docs/view.md.
"""
