"""The analysis stage's options: one frozen dataclass, unknown keys rejected."""

from __future__ import annotations

from dataclasses import dataclass

from detect.settings import settings_from_dict

SUN_MODELS = ("pillbox", "buie", "gaussian")


@dataclass(frozen=True)
class AnalysisConfig:
    """Options of :func:`recon.analysis.analyse`.

    Use :meth:`from_dict` for user input: it rejects misspelt keys and bad values.
    """

    slope_error_mrad: float = 2.0  # intra-facet slope error sigma per axis (not measurable)
    sun: str = "pillbox"  # sun shape: pillbox | buie | gaussian
    sun_half_angle_mrad: float = 4.65  # pillbox half-angle (and Buie's solar disc edge)
    sun_sigma_mrad: float = 2.6  # gaussian sun, 1D sigma (Bendt-Rabl's sigma_sun)
    circumsolar_ratio: float = 0.02  # Buie CSR, fraction of power in the aureole
    rays: int = 400_000  # Monte Carlo rays per trace, spread over the facets by area
    seed: int = 0  # RNG seed of the ray trace (the same for measured and ideal traces)
    tolerance_mrad: float = 0.5  # canting below this needs no correction
    significance_sigma: float = 2.0  # a correction is suggested only beyond this many sigma
    worst_facets: int = 10  # rows of the worst-facets table

    def __post_init__(self) -> None:
        if self.sun not in SUN_MODELS:
            raise ValueError(f"analysis.sun must be one of {SUN_MODELS}, got {self.sun!r}")
        for name in ("slope_error_mrad", "circumsolar_ratio", "tolerance_mrad"):
            if getattr(self, name) < 0:
                raise ValueError(f"analysis.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("sun_half_angle_mrad", "sun_sigma_mrad", "significance_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"analysis.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.circumsolar_ratio < 0.9 and self.sun == "buie":
            raise ValueError(
                f"analysis.circumsolar_ratio must be in (0, 0.9), got {self.circumsolar_ratio}"
            )
        if self.rays < 1000:
            raise ValueError(f"analysis.rays must be at least 1000, got {self.rays}")

    @classmethod
    def from_dict(cls, data: dict, source: str = "analysis") -> AnalysisConfig:
        """Give the config of a parsed table; unknown keys raise a ValueError naming them."""
        return settings_from_dict(cls, data, source)
