"""The comparison report (`labrig report`) and the model fit stored as an analysis (`labrig fit`)."""

from labrig.report.build import build_report, default_report_path
from labrig.report.session_fit import StoredFit, fit_session, load_fits

__all__ = ["StoredFit", "build_report", "default_report_path", "fit_session", "load_fits"]
