"""Vision front end: ArUco markers in a camera image -> feature ids and unit bearings."""
