"""Load-cell and bar-encoder sources (CAN via python-can, serial via pyserial), decoders, emulators."""
