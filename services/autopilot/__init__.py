"""The fully autonomous baseline: the camera flies the velocity law (4) itself."""
