"""The `preview` service: the camera image as JPEG for a thin link."""
