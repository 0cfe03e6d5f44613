"""The wire, Qt-free: protocol frames and decoder, the serial link, the virtual
robot and its worlds."""
