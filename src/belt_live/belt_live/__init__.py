"""belt_live: the running graph on a local Foxglove WebSocket (docs/reports.md, Watching live)."""
