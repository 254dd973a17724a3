"""The `viz` service: the live bus in Foxglove (scene.py converts, service.py serves)."""
