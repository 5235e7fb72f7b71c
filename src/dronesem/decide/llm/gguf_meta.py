"""GGUF metadata, read the one way (the decision backend checks an adapter's
``general.type`` with it, the evaluation and the adapter reader too)."""

from __future__ import annotations


def gguf_field(reader, name: str):
    """A GGUF metadata value of a ``gguf.GGUFReader``: a string decoded, a number
    as it is; None when the file has no such key."""
    import gguf

    f = reader.fields.get(name)
    if f is None:
        return None
    v = f.parts[f.data[0]]
    return bytes(v).decode("utf-8", "replace") if f.types and f.types[0] == gguf.GGUFValueType.STRING else v[0]
