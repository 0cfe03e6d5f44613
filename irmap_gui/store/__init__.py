"""What lasts, Qt-free: recording, replay, session files and exporters."""
