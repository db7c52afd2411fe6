"""Shared base classes and field types of the on-disk models."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field


class Strict(BaseModel):
    """Base of every file this project writes: unknown keys and non-finite numbers are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Matrix4 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4, description="4x4 row-major homogeneous transform"),
]
Matrix6 = Annotated[
    list[Annotated[list[float], Field(min_length=6, max_length=6)]],
    Field(min_length=6, max_length=6),
]


class InputFile(Strict):
    """A file a stage read, for provenance."""

    path: str = Field(description="path as given on the command line")
    sha256: str | None = Field(None, description="hex SHA-256 of the file's bytes (null for stdin)")


class Provenance(Strict):
    """Who made a file, from what."""

    tool: str = Field("pixart_cli", description="tool name")
    tool_version: str = Field(description="pixart_cli version")
    argv: list[str] = Field(default_factory=list, description="command line")
    inputs: list[InputFile] = Field(default_factory=list, description="files read")
    created_utc: str | None = Field(None, description="ISO 8601 time the file was written")


def omit_none(data: dict[str, Any], *keys: str) -> dict[str, Any]:
    """``data`` without those of ``keys`` whose value is None: an optional field added later is
    left out of files that do not use it, so they stay byte-for-byte as before."""
    for key in keys:
        if data.get(key) is None:
            data.pop(key, None)
    return data
