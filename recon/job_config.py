"""The job's options from one TOML file: ``[detection]``, ``[reconstruction]``, ``[analysis]``.

Example::

    [detection]               # recon.detect_image.DetectConfig (its plain settings)
    prior_sigma_m = 3.0       # what the drone's position prior is good to (1 sigma)
    min_confidence = 0.5      # corners below are not reported

    [reconstruction]          # recon.block.BlockConfig
    first_gate_px = 40.0
    [reconstruction.bundle]   # recon.bundle.BundleConfig
    robust_loss = "huber"
    [reconstruction.gaps]     # recon.gap_pairs.GapPairConfig
    max_gap_px = 3.0
    [reconstruction.tied_ids] # recon.tied_ids.TiedIdsConfig
    min_rival_ratio = 2.0

    [analysis]                # recon.analysis.AnalysisConfig
    slope_error_mrad = 2.5

Every table and key is checked: a misspelt one is an error naming the file and the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from recon.analysis import AnalysisConfig
from recon.block import BlockConfig
from recon.checks import InputError
from recon.detect_image import DetectConfig
from recon.gap_pairs import GapPairConfig
from recon.pipeline import PipelineConfig
from recon.tied_ids import TiedIdsConfig

_TABLES = {"detection", "reconstruction", "analysis", "colmap_check"}


@dataclass(frozen=True)
class JobConfig:
    """Options of the whole job."""

    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    detection: DetectConfig = field(default_factory=DetectConfig)
    tied_ids: TiedIdsConfig = field(default_factory=TiedIdsConfig)


def load_job_config(path: Path | None) -> JobConfig:
    """Read a job configuration; None gives the defaults.

    Raises
    ------
    InputError
        Unreadable TOML, an unknown table or key, or a bad value (the message names them).
    """
    if path is None:
        return JobConfig()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: configuration file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: not readable TOML ({exc})") from None
    unknown = sorted(set(data) - _TABLES)
    if unknown:
        raise InputError(f"{path}: unknown table or key {unknown[0]!r} (known: {sorted(_TABLES)})")
    try:
        detection = DetectConfig.from_dict(data.get("detection", {}))
        reconstruction = dict(data.get("reconstruction", {}))
        gaps = GapPairConfig.from_dict(reconstruction.pop("gaps", {}))
        tied_ids = TiedIdsConfig.from_dict(reconstruction.pop("tied_ids", {}))
        block = BlockConfig.from_dict(reconstruction)
        analysis = AnalysisConfig.from_dict(data.get("analysis", {}), source="analysis")
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: {exc}") from None
    check = data.get("colmap_check", True)
    if not isinstance(check, bool):
        raise InputError(f"{path}: colmap_check must be true or false")
    return JobConfig(
        PipelineConfig(block=block, colmap_check=check, gaps=gaps), analysis, detection, tied_ids
    )
