"""Measured against predicted: repeats aggregated per frequency, forward/backward regions and peaks, residuals."""

from labrig.analysis.compare.aggregate import SpeedCurve, aggregate_repeats, curve_from_model
from labrig.analysis.compare.regions import Gap, Region, RegionOptions, RegionSet, detect_regions
from labrig.analysis.compare.residuals import (
                                       ComparisonRow,
                                       CurveResiduals,
                                       compare_regions,
                                       curve_residuals,
                                       predicted_at,
)

__all__ = [
    "ComparisonRow", "CurveResiduals", "Gap", "Region", "RegionOptions", "RegionSet", "SpeedCurve",
    "aggregate_repeats", "compare_regions", "curve_from_model", "curve_residuals", "detect_regions", "predicted_at",
]
