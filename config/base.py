"""The base of every settings model: unknown keys are errors, numbers are finite (inf and NaN are
refused), values are immutable once loaded."""

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    """Settings section that rejects keys it does not know (a typo must not be silently ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
