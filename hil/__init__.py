"""Hardware-in-the-loop bridge: the DBC wire protocol, python-can and framed-serial
links, paced replay, the headset device emulator, bus recording and accounting."""
