"""Ultrasonix / SonixRP ``.rf`` files (RF of a Sonix scanner, saved by Sonix RP or Exam).

Layout (docs/FORMATS.md, "Ultrasonix .rf"): a 76-byte header of 19 little-endian int32
``type, frames, w, h, ss, ul_x, ul_y, ur_x, ur_y, br_x, br_y, bl_x, bl_y, probe, txf, sf,
dr, ld, extra``, where ``w`` is the number of lines, ``h`` the samples per line, ``ss``
the bits per sample (16), ``txf`` the transmit frequency in Hz, ``sf`` the sampling
frequency in Hz and ``dr`` the frame rate in frames/s. Then ``frames`` frames of
``w x h`` little-endian int16, each line's ``h`` samples contiguous, i.e. one frame is
``(n_lines, n_samples)`` in C order. Older software put a 4-byte tag (the frame number)
before every frame; which layout a file has is decided from its size, and any other size
is rejected. The samples are memory-mapped, so a file of any size opens at once.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io.container import FrameSource, RFScan
from vibroelasto.io.guard import check_regular_file, file_identity, open_regular
from vibroelasto.io.sidecar import ReaderOptions, resolve_metadata

HEADER_FIELDS = ("type", "frames", "w", "h", "ss", "ul_x", "ul_y", "ur_x", "ur_y", "br_x",
                 "br_y", "bl_x", "bl_y", "probe", "txf", "sf", "dr", "ld", "extra")
HEADER_FORMAT = "<19i"
HEADER_SIZE = struct.calcsize(HEADER_FORMAT)  # 76 bytes
TAG_SIZE = 4
SAMPLE_DTYPE = np.dtype("<i2")
#: Ultrasonix data type codes that hold RF (udtRF = 16).
RF_TYPES = {16: "RF"}
#: Probes by the header's ``probe`` code: (name, elements, element pitch in metres). From
#: the Ultrasonix SDK's probe table (probes.xml) as the MUSiiC toolkit (Johns Hopkins)
#: restates it for the L14-5/38: code 2, 128 elements, pitch 300 um. Only codes whose
#: geometry is documented are here; any other leaves the line pitch to the options.
PROBES = {2: ("L14-5/38", 128, 300e-6)}


@dataclass(frozen=True)
class SonixHeader:
    """The 19 header fields, by name (see :data:`HEADER_FIELDS`)."""
    type: int
    frames: int
    w: int
    h: int
    ss: int
    ul_x: int
    ul_y: int
    ur_x: int
    ur_y: int
    br_x: int
    br_y: int
    bl_x: int
    bl_y: int
    probe: int
    txf: int
    sf: int
    dr: int
    ld: int
    extra: int

    def pack(self) -> bytes:
        return struct.pack(HEADER_FORMAT, *(getattr(self, n) for n in HEADER_FIELDS))

    def sizes(self) -> tuple[int, int]:
        """Expected file sizes in bytes: ``(untagged, tagged)``."""
        frame = self.w * self.h * SAMPLE_DTYPE.itemsize
        return HEADER_SIZE + self.frames * frame, HEADER_SIZE + self.frames * (TAG_SIZE + frame)


def read_header(path) -> SonixHeader:
    """The header of an ``.rf`` file, checked for a plausible RF layout."""
    path = Path(path)
    check_regular_file(path)
    with open(path, "rb") as fh:
        raw = fh.read(HEADER_SIZE)
    if len(raw) < HEADER_SIZE:
        raise CorruptFileError(f"is {len(raw)} bytes long, shorter than the {HEADER_SIZE}-byte "
                               "Ultrasonix header; the file is truncated or not an .rf file",
                               path=path)
    hdr = SonixHeader(*struct.unpack(HEADER_FORMAT, raw))
    if hdr.type not in RF_TYPES:
        raise SchemaError(f"header type={hdr.type} is not RF (expected 16, udtRF); B-mode, "
                          "colour and Doppler .rf types are not read", path=path)
    if hdr.ss != 16:
        raise SchemaError(f"header ss={hdr.ss} bits per sample, expected 16 (int16 RF)",
                          path=path)
    for name in ("w", "h"):
        if getattr(hdr, name) < 1:
            raise SchemaError(f"header {name}={getattr(hdr, name)} must be >= 1 (w = lines, "
                              "h = samples per line)", path=path)
    if hdr.frames < 2:
        raise SchemaError(f"header frames={hdr.frames}; at least 2 frames are needed to "
                          "measure motion", path=path)
    return hdr


def read_ultrasonix(path, opts: ReaderOptions = ReaderOptions()) -> RFScan:
    """Open an Ultrasonix ``.rf`` file as an :class:`RFScan` (memory-mapped).

    The header lacks the speed of sound: it comes from the options or the documented
    default (reported in ``defaults_used``). ``txf``, ``sf`` and ``dr`` are read in Hz,
    Hz and frames/s; a zero there must be supplied as an option. The line pitch comes
    from the probe code and the line density: for a probe of :data:`PROBES`, ``ld`` lines
    span its aperture, so the lines are ``elements x pitch / ld`` apart (the header's
    own description of ``ld``); for another probe code it is an option or the default.
    """
    path = Path(path)
    identity = file_identity(os.stat(check_regular_file(path)))
    hdr = read_header(path)
    untagged, tagged = hdr.sizes()
    # the samples are mapped from a descriptor checked to be the file whose header was read
    with open_regular(path, identity=identity) as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == untagged:
            data = np.memmap(fh, dtype=SAMPLE_DTYPE, mode="r", offset=HEADER_SIZE,
                             shape=(hdr.frames, hdr.w, hdr.h))
        elif size == tagged:
            rec = np.dtype([("tag", "<i4"), ("rf", SAMPLE_DTYPE, (hdr.w, hdr.h))])
            data = np.memmap(fh, dtype=rec, mode="r", offset=HEADER_SIZE,
                             shape=(hdr.frames,))["rf"]
    if size not in (untagged, tagged):
        raise CorruptFileError(
            f"is {size} bytes but its header (frames={hdr.frames}, w={hdr.w} lines, "
            f"h={hdr.h} samples) implies {untagged} bytes (untagged frames) or {tagged} "
            "bytes (a 4-byte tag before each frame); the file is truncated or its header "
            "is wrong", path=path)
    found = {"sampling_frequency_hz": hdr.sf if hdr.sf > 0 else None,
             "center_frequency_hz": hdr.txf if hdr.txf > 0 else None,
             "frame_rate_hz": hdr.dr if hdr.dr > 0 else None}
    found["line_pitch_m"], notes = probe_line_pitch(hdr)
    meta, used = resolve_metadata(opts, found, where=path, hints={
        "sampling_frequency_hz": f"header sf={hdr.sf}",
        "center_frequency_hz": f"header txf={hdr.txf}",
        "frame_rate_hz": f"header dr={hdr.dr}"})
    return RFScan(rf=FrameSource(data, transform=np.array), source=str(path),
                  format="ultrasonix", defaults_used=used, notes=notes, **meta)


def probe_line_pitch(hdr: SonixHeader) -> tuple[float | None, tuple]:
    """The line pitch a header's probe code and line density give (None where the probe
    is not in :data:`PROBES` or ``ld`` is not positive), with a note saying how."""
    probe = PROBES.get(hdr.probe)
    if probe is None and hdr.probe == 0:     # no probe code written
        return None, ()
    if probe is None:
        return None, (f"probe={hdr.probe} (a probe code whose geometry this reader does not "
                      f"know; line density ld={hdr.ld}): the line pitch is not read from "
                      "the header",)
    name, n_elements, pitch_m = probe
    if hdr.ld <= 0:
        return None, (f"probe={hdr.probe} ({name}), but line density ld={hdr.ld}: the line "
                      "pitch is not read from the header",)
    line_pitch_m = n_elements * pitch_m / hdr.ld    # ld lines across the whole aperture
    return line_pitch_m, (f"line_pitch_m={line_pitch_m:g} from the header: probe="
                          f"{hdr.probe} ({name}, {n_elements} elements {pitch_m * 1e3:g} mm "
                          f"apart) with line density ld={hdr.ld}",)
