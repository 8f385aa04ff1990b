"""Stability measures for large packings along the whole approach to failure (docs/method/large-n.md):
Hill's condition and the second-order work (:mod:`.hill`), flutter against the damping (:mod:`.flutter`),
avalanches of status changes (:mod:`.avalanches`) and the non-affine motion (:mod:`.nonaffine`), on plain
arrays and scipy.sparse matrices in the project's conventions (of the rest of granfail only the PETSc
runtime, for MUMPS factorisations of bordered matrices)."""
from .common import (StabilityError, admissible_basis, annihilated_subspace, constraint_basis, dof_masses,
                     symmetric_part)
from .hill import (HILL_LAPACK_MAX_DOFS, HillResult, compliance, hill_inertia, hill_spectrum,
                   path_second_order_work, quasistatic_velocity)
from .flutter import (FLUTTER_LAPACK_MAX_DOFS, FlutterResult, damped_exponents, flutter_spectrum, growth_rates,
                      modal_roots, stiffness_proportional_damping)
from .avalanches import Avalanches, avalanche_count_vs_gap, avalanche_statistics, avalanches, contact_points
from .nonaffine import affine_fit, d2min, neighbour_pairs, nonaffine_field, participation_ratio

__all__ = [
    "FLUTTER_LAPACK_MAX_DOFS", "HILL_LAPACK_MAX_DOFS", "Avalanches", "FlutterResult", "HillResult", "StabilityError",
    "admissible_basis", "affine_fit", "annihilated_subspace", "avalanche_count_vs_gap", "avalanche_statistics",
    "avalanches", "compliance", "constraint_basis", "contact_points", "d2min", "damped_exponents", "dof_masses",
    "flutter_spectrum", "growth_rates", "hill_inertia", "hill_spectrum", "modal_roots", "neighbour_pairs",
    "nonaffine_field", "participation_ratio", "path_second_order_work", "quasistatic_velocity",
    "stiffness_proportional_damping", "symmetric_part"
]
