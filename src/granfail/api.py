"""The single-run Python API: a scene with prepare and load steps."""
from __future__ import annotations

import os

from .params import ParameterError, SceneParams, from_mapping
from .protocols import LoadingProtocol, LoadResult, PreparationProtocol, PreparationReport, load, prepare
from .recording import RunWriter

__all__ = ["Scene"]


class Scene:
    """One packing: its parameters, its state and the protocols applied to it.

    ``Scene(n=16, seed=0)`` or ``Scene(params=SceneParams(...))``; keyword
    arguments are the fields of :class:`~granfail.params.SceneParams`
    (contact-law fields such as ``mu`` are accepted at the top level).
    """

    def __init__(self, params: SceneParams | None = None, **kw):
        if params is not None and kw:
            raise ParameterError("give either params or keyword parameters, not both")
        self.params = params if params is not None else from_mapping(kw)
        self.state = None
        self.preparation: PreparationReport | None = None

    def prepare(self, protocol: PreparationProtocol = PreparationProtocol(), progress=None) -> PreparationReport:
        """Run the preparation of Sec. II D from a fresh initial state."""
        self.state, self.preparation = prepare(self.params, protocol, progress=progress)
        return self.preparation

    def load(self, protocol: LoadingProtocol = LoadingProtocol(), out: str | os.PathLike | None = None,
             progress=None) -> LoadResult:
        """Load until failure (Sec. II E). With ``out``, the run file is written
        there (see :mod:`granfail.recording`); the result is returned either way."""
        if self.state is None:
            self.prepare()
        if out is None:
            return load(self.state, self.params, protocol, progress=progress)
        writer = RunWriter(out, self.params)
        ok = False
        try:
            writer.set_attrs(preparation=self.preparation.to_dict() if self.preparation else {},
                             loading=protocol.to_dict())
            result = load(self.state, self.params, protocol, recorder=writer, progress=progress)
            ok = True
            return result
        finally:
            writer.close(complete=ok)
