"""Readers, the RF container, the native product files and atomic writes."""
from vibroelasto.io.container import FrameSource, RFScan, Truth
from vibroelasto.io.native import NativeRFWriter, read_native, write_native
from vibroelasto.io.readers import detect_format, read_rf

__all__ = ["FrameSource", "RFScan", "Truth", "NativeRFWriter", "read_native", "write_native",
           "detect_format", "read_rf"]
