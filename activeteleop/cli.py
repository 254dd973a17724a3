"""Command-line entry point (placeholder while the package is assembled)."""


def main() -> None:
    raise SystemExit("activeteleop: not yet assembled")
