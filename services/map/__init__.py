"""The fleet's map service: one world map merged from every vehicle's feature list."""
