"""Studies above the chapters (thesis Ch. 4): the error analysis of Sec. 4.2 and Monte-Carlo
robustness studies of the chapters' closed loops under sampled parameter uncertainty.

- :mod:`~drake_stableinv.studies.error_analysis`: truncation (Theorem 6) and computing-error
  (Theorem 7) scans.
- :mod:`~drake_stableinv.studies.robustness`: the study runner on serial, process-pool and Dask
  backends, its result and summary, and the ``drake-stableinv study`` command.
- :mod:`~drake_stableinv.studies.cases`: the built-in cases (Ch. 5 and Ch. 6).
"""

from drake_stableinv.studies.cases import (
    STUDY_ROBOTS,
    FlexibleJointStudy,
    MakeStudyCase,
    TwoLinkStudy,
)
from drake_stableinv.studies.error_analysis import (
    ErrorScan,
    FeedforwardPerturbationScan,
    FitExponentialRate,
    FitPowerLaw,
    TruncationErrorScan,
)
from drake_stableinv.studies.robustness import (
    BACKENDS,
    ProgressPrinter,
    RunStudy,
    RunStudyCommand,
    SampleParameters,
    StudyResult,
    Summarize,
)

__all__ = [
    "BACKENDS",
    "STUDY_ROBOTS",
    "ErrorScan",
    "FeedforwardPerturbationScan",
    "FitExponentialRate",
    "FitPowerLaw",
    "FlexibleJointStudy",
    "MakeStudyCase",
    "ProgressPrinter",
    "RunStudy",
    "RunStudyCommand",
    "SampleParameters",
    "StudyResult",
    "Summarize",
    "TruncationErrorScan",
    "TwoLinkStudy",
]
