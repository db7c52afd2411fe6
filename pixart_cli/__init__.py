"""pixart_cli: calibrate a ceiling array of PixArt IR point cameras from their raw CAN stream."""

__version__ = "0.1.0"
