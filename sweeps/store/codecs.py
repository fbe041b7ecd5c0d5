"""The codec pipeline of every array the store creates: zstd, then a crc32c checksum.

The checksum is the last codec, so any Zarr reader, plain ``xarray.open_zarr`` included,
refuses a chunk whose bytes changed; arrays of stores made before keep their codecs and
read, grow and resume as they are.
"""

from __future__ import annotations

import zarr

#: new arrays end their codec pipeline with a crc32c checksum (tests switch it off to make old-layout stores)
CHUNK_CHECKSUMS = True


def chunk_compressors() -> tuple:
    """The bytes-to-bytes codecs of an array the store creates: zarr's default zstd (level 0), then crc32c.

    The checksum is the last codec, so a reader checks it before it decompresses anything,
    and any zarr 3 reader refuses a chunk with a changed byte. Without CHUNK_CHECKSUMS: zstd alone.
    """
    zstd = zarr.codecs.ZstdCodec(level=0, checksum=False)
    return (zstd, zarr.codecs.Crc32cCodec()) if CHUNK_CHECKSUMS else (zstd,)


def new_array(group, name: str, **kwargs):
    """group.create_array(name, ...) with the store's codecs (chunk_compressors)."""
    return group.create_array(name, compressors=chunk_compressors(), **kwargs)


def zarr_encoding(names) -> dict:
    """xarray ``to_zarr`` encoding giving each of `names` the store's codecs (chunk_compressors)."""
    return {name: {"compressors": chunk_compressors()} for name in names}
