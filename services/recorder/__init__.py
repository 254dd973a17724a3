"""The recorder service: the bus into MCAP files (recorder.McapRecorder; service.main)."""
