"""granfail: what triggers failure in frictional granular packings.

A 2D soft-disk DEM in a biaxial box (Welker & McNamara, PRE 79, 061305, 2009,
Sec. II), the stiffness matrix of the contact network as a sparse PETSc
matrix, and its null modes with SLEPc (Sec. III).

Quick start::

    import granfail as gf
    scene = gf.Scene(n=16, seed=0)
    prep = scene.prepare()            # PreparationReport: kinetic energy per stage
    result = scene.load(out="run.h5")  # LoadResult: series, events, failure time, R
"""
from ._version import __version__  # noqa: E402

from .params import ContactLaw, ParameterError, SceneParams, WallSpec  # noqa: E402
from .dem.scene import State, initial_state  # noqa: E402
from .dem.contacts import EventLog, ContactNetwork, contact_network  # noqa: E402
from .dem.failure import FailureCriterion  # noqa: E402
from .dem.protocols import (LoadCheckpoint, LoadingProtocol, LoadInterrupted, LoadResult, PreparationProtocol,  # noqa: E402
                        PreparationReport, load, prepare)
from .io.checksums import RunFileError  # noqa: E402
from .io.recording import RunWriter  # noqa: E402
from .io.runfile import RunFile  # noqa: E402
from .api import RunOutcome, Scene, TriggerOptions, TriggerReport, resume_run, run_to_folder, trigger_run  # noqa: E402
from .trigger.analysis import analyze_run as analyse_trigger  # noqa: E402

__all__ = ["__version__", "TriggerOptions", "TriggerReport", "trigger_run", "analyse_trigger", "ContactLaw", "ParameterError", "SceneParams", "WallSpec", "State", "initial_state",
           "EventLog", "ContactNetwork", "contact_network", "FailureCriterion", "LoadingProtocol", "LoadResult",
           "PreparationProtocol", "PreparationReport", "load", "prepare", "RunFile", "RunFileError", "RunWriter",
           "Scene", "LoadCheckpoint", "LoadInterrupted", "RunOutcome", "run_to_folder", "resume_run"]
