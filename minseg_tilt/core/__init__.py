"""Pure estimation and stream-parsing core: numpy, scipy and the standard library only."""
