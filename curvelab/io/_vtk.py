"""VTK XML data-array types, shared by the writer and the reader of our own files."""

VTK_TYPES = {
    "f8": "Float64",
    "f4": "Float32",
    "i8": "Int64",
    "i4": "Int32",
    "i2": "Int16",
    "i1": "Int8",
    "u8": "UInt64",
    "u4": "UInt32",
    "u2": "UInt16",
    "u1": "UInt8",
}
VTK_DTYPES = {v: k for k, v in VTK_TYPES.items()}  # "Float64" -> "f8", for the reader
