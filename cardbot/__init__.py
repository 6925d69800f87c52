"""cardbot: a natural-language tabletop robot assistant (Lang-UNet + a Dobot Magician)."""

__version__ = "0.1.0"
