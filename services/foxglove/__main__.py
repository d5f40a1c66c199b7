"""``python -m services.foxglove --config FILE [--name INSTANCE] [--host HOST]``."""

from services.runtime.process import run_module_main

if __name__ == "__main__":
    raise SystemExit(run_module_main("foxglove"))
