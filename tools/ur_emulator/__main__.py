"""``python -m tools.ur_emulator``: see :mod:`tools.ur_emulator.command`."""

from tools.ur_emulator.command import main

raise SystemExit(main())
