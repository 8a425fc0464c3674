"""structprior: structural priors for serial robot arms (method §1–§3) and reusable prior modules.

"method §N" in docstrings and comments is section N of docs/method.md.

from structprior import extract_chain, build_prior
prior = build_prior(extract_chain("robots/iiwa7.urdf"))
prior.P  # N×N attention bias prior, P = C − D + S
"""

from structprior.chain import Chain, Joint, extract_chain
from structprior.errors import StructPriorError
from structprior.layout import ObsField, ObsLayout
from structprior.prior import SCHEMA_VERSION, StructuralPrior, build_prior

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
