"""HGO attitude companion: the paper's high-gain observer and reference-model controller over MAVLink."""

__version__ = "0.1.0"
