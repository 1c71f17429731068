"""The end-to-end demo (``wiros demo``): a simulated office with virtual routers, the full node graph, a report."""
