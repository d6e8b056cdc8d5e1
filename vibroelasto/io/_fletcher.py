"""The Numba kernels of :mod:`vibroelasto.io.chunks`: HDF5's Fletcher-32 checksum, exactly.

Apart from :mod:`~vibroelasto.io.chunks` so that reading a file's metadata (and every
command that only opens one) does not import Numba: the chunk readers and writers import
this module where they first compute a checksum.
"""
from __future__ import annotations

import sys

import numpy as np
from numba import njit

#: Words summed between two reductions in HDF5's H5_checksum_fletcher32.
_BLOCK_WORDS = 360
#: Weight of word i of a full block in that block's share of sum2: 360 - i.
_WEIGHTS = (_BLOCK_WORDS - np.arange(_BLOCK_WORDS)).astype(np.uint32)
#: Shift that turns a native uint16 into HDF5's big-endian word (0 on a big-endian host).
_SWAP = 8 if sys.byteorder == "little" else 0
_M32 = 0xFFFFFFFF


@njit(cache=True, nogil=True, inline="always")
def _word(x):
    # HDF5 takes each 16-bit word big-endian: (data[0] << 8) | data[1]; with _SWAP = 0
    # (a big-endian host) this is (x & 0xff) | x = x.
    x = np.uint32(x)
    return np.uint32(((x & np.uint32(0xFF)) << np.uint32(_SWAP)) | (x >> np.uint32(_SWAP)))


@njit(cache=True, nogil=True, inline="always")
def _fold(s):
    return (s & 0xFFFF) + (s >> 16)


@njit(cache=True, nogil=True)
def fletcher32_bytes(data):
    # HDF5 H5checksum.c, H5_checksum_fletcher32, per block of L <= 360 words w_0..w_{L-1}:
    #     for each word: sum1 += w_i; sum2 += sum1          (uint32, wrapping)
    #     then sum1, sum2 = fold(sum1), fold(sum2)          fold(s) = (s & 0xffff) + (s >> 16)
    # Unrolled, a block adds  sum1 += sum_i w_i  and  sum2 += L * sum1_before + sum_i (L - i) w_i,
    # modulo 2^32 (wrap-around addition is associative, so this is the same uint32 result);
    # the two sums over i have no serial chain, so the inner loop vectorizes.
    n = data.shape[0]
    n_words = n // 2
    words = data[:2 * n_words].view(np.uint16)
    sum1 = 0   # int64 holding a uint32 value
    sum2 = 0
    n_full = n_words // _BLOCK_WORDS
    for blk in range(n_full):                 # full blocks: a fixed trip count vectorizes
        pos = blk * _BLOCK_WORDS
        a = np.uint32(0)
        b = np.uint32(0)
        for i in range(_BLOCK_WORDS):
            w = _word(words[pos + i])
            a = np.uint32(a + w)
            b = np.uint32(b + _WEIGHTS[i] * w)
        sum2 = (sum2 + _BLOCK_WORDS * sum1 + np.int64(b)) & _M32
        sum1 = _fold((sum1 + np.int64(a)) & _M32)
        sum2 = _fold(sum2)
    pos = n_full * _BLOCK_WORDS
    length = n_words - pos
    if length:                                # a short last block: weights length - i
        skip = _BLOCK_WORDS - length
        a = np.uint32(0)
        b = np.uint32(0)
        for i in range(length):
            w = _word(words[pos + i])
            a = np.uint32(a + w)
            b = np.uint32(b + _WEIGHTS[skip + i] * w)
        sum2 = (sum2 + length * sum1 + np.int64(b)) & _M32
        sum1 = _fold((sum1 + np.int64(a)) & _M32)
        sum2 = _fold(sum2)
    if n % 2:
        # an odd trailing byte is the high byte of a last word: sum1 += data[n-1] << 8
        sum1 = (sum1 + (np.int64(data[n - 1]) << 8)) & _M32
        sum2 = (sum2 + sum1) & _M32
        sum1 = _fold(sum1)
        sum2 = _fold(sum2)
    sum1 = _fold(sum1)
    sum2 = _fold(sum2)
    return (sum2 << 16) | sum1


@njit(cache=True, nogil=True)
def stored_checksum_matches(buf, start, n_bytes):
    """Does the checksum of ``buf[start:start+n_bytes]`` match the 4 bytes after it?

    HDF5's H5Zfletcher32.c reads the stored value little-endian (UINT32DECODE) and also
    accepts the value with the bytes swapped within each 16-bit half (written by HDF5
    before 1.6.3)."""
    computed = fletcher32_bytes(buf[start:start + n_bytes])
    t = start + n_bytes
    stored = (np.int64(buf[t]) | (np.int64(buf[t + 1]) << 8) | (np.int64(buf[t + 2]) << 16)
              | (np.int64(buf[t + 3]) << 24))
    reversed_ = ((computed & 0x00FF00FF) << 8) | ((computed >> 8) & 0x00FF00FF)
    return stored == computed or stored == reversed_
