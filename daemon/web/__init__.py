"""The operator's screens served by the daemon: the browser page (live trace, results, plan,
devices, controls, history) and a live Foxglove server; they share the control socket's one path."""
