"""Baselines fitted and run through the same interface as GBIRL (see ``service.irl.fit``)."""

from .bc import fit_bc
from .idm import IDM_DEFAULT, fit_idm, fit_idm_default

__all__ = ["IDM_DEFAULT", "fit_bc", "fit_idm", "fit_idm_default"]
