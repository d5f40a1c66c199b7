"""The cell, safety and robot configs hricell ships with: TOML files installed with the
package, so the commands' defaults (``configs/demo.toml``) work from any directory and
from a ``pip install`` without the checkout.

A config names the files it uses relative to its own folder (``robot =
"robots/lrmate200ib_opw.toml"``), so finding the top-level file is enough.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["CONFIGS_DIR", "resolve"]

#: The folder of the shipped configs, wherever hricell is installed.
CONFIGS_DIR = Path(__file__).resolve().parent


def resolve(path: str | Path) -> Path:
    """The config file a user means by ``path``.

    ``path`` itself when it exists (a user's own config, or the checkout's); otherwise,
    when it names a shipped config (``configs/...``, relative), the installed copy.

    Args:
        path: As typed on the command line.

    Returns:
        The file to read; ``path`` unchanged when neither exists, so the caller's error
        names what the user typed.
    """
    given = Path(path)
    if given.exists() or given.is_absolute():
        return given
    parts = given.parts
    if len(parts) > 1 and parts[0] == "configs":
        shipped = CONFIGS_DIR.joinpath(*parts[1:])
        if shipped.is_file():
            return shipped
    return given
