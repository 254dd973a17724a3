"""`activeteleop chaos`: a fault campaign against a running stack (docs/reliability.md)."""
