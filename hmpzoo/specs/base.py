"""The base of every spec model: strict (unknown keys rejected), validated on assignment."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Spec(BaseModel):
    """A section of a YAML spec. Unknown keys and wrong types are errors."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, protected_namespaces=())
