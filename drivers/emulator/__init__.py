"""Emulators of the lab hardware: the Katana 450 motor bus (and, alongside, the tracker)."""
