"""``python -m bridge.cli``: the ``vesselguide`` command."""

from bridge.cli.main import entry_point

entry_point()
