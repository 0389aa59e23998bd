"""The installed software version, recorded with every log and result."""

from importlib.metadata import PackageNotFoundError, version


def software_version() -> str:
    try:
        return version("stemflex")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"
