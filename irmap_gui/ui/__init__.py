"""Qt only: main window, views, docks, the calibration wizard and the worker."""
