"""Robot drivers behind one interface (``drivers.base``); torch-free like ``runtime``."""
