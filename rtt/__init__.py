"""The command line, launchers and experiments of rtt."""


def version() -> str:
    """The installed distribution's version ("unknown" from a never-installed source tree)."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("rtt")
    except PackageNotFoundError:
        return "unknown"


# Exit status of a command stopped by Ctrl-C (the shell's 128 + SIGINT).
INTERRUPTED = 130
