"""Data: the Parquet case format, NGSIM and CommonRoad readers, merge extraction, synthetic data.

Submodules: :mod:`merge_env.data.cases` (on-disk case format), :mod:`merge_env.data.ngsim`
(NGSIM reader / writer), :mod:`merge_env.data.extract` (merge-case extraction),
:mod:`merge_env.data.commonroad` (CommonRoad scenarios, extra ``commonroad``) and
:mod:`merge_env.data.synthetic` (simulator-based generator). Only the case format is imported
here; the others load on first use.
"""

from merge_env.data.cases import (
    SCHEMA_VERSION,
    CaseFormatError,
    read_case_table,
    read_cases,
    write_case_dir,
    write_cases,
)

__all__ = [
    "SCHEMA_VERSION",
    "CaseFormatError",
    "read_case_table",
    "read_cases",
    "write_case_dir",
    "write_cases",
]
