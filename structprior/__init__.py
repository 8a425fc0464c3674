"""structprior: structural priors for serial robot arms (method §1–§3) and reusable prior modules.

"method §N" in docstrings and comments is section N of docs/method.md.

from structprior import extract_chain, build_prior
prior = build_prior(extract_chain("robots/iiwa7.urdf"))
prior.P  # N×N attention bias prior, P = C − D + S
"""

from importlib import import_module

from structprior.errors import StructPriorError
from structprior.layout import ObsField, ObsLayout

# Imported on first use (PEP 562), so `structprior.policy` runs with numpy and onnxruntime alone: the
# chain and prior modules need yourdfpy, trimesh and lxml, which a robot computer may not have.
_LAZY = {"Chain": "chain", "Joint": "chain", "extract_chain": "chain", "SCHEMA_VERSION": "prior",
         "StructuralPrior": "prior", "build_prior": "prior"}  # fmt: skip


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f"structprior.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'structprior' has no attribute {name!r}")


__all__ = [
    "Chain",
    "Joint",
    "ObsField",
    "ObsLayout",
    "SCHEMA_VERSION",
    "StructPriorError",
    "StructuralPrior",
    "build_prior",
    "extract_chain",
]
