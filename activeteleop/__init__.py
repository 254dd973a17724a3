"""activeteleop: assisted bilateral teleoperation of a camera quadrotor (README)."""


def installed_version() -> str:
    """The installed package's version, or "unknown" for a source tree never installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("activeteleop")
    except PackageNotFoundError:
        return "unknown"
