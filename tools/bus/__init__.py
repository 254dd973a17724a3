"""The running stack's bus from a terminal: `activeteleop topic` and `activeteleop vehicle`."""
