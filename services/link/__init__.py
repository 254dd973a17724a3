"""The `link` relay: an impaired radio link between the ground station and the vehicle."""
