"""``python -m irmap_gui`` starts the desktop application, like ``irmap-gui``."""

import sys


def main() -> int:
    from irmap_gui.ui.app import main as gui_main

    return gui_main()


if __name__ == "__main__":
    sys.exit(main())
