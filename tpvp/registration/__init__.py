"""Non-rigid registration of the previous cycle's model onto this cycle's partial scan.

Embedded deformation (ED, Sumner et al. 2007) as in the paper's Sec. III-A: graph nodes
``n_j`` come from voxel down-sampling the prior ``P``; each prior point ``p_i`` is attached to
its ``K_a`` nearest nodes with normalised Gaussian weights ``w_ij``; every node carries a
rotation ``R_j = exp([omega_j]_x)`` (axis-angle, exponential map) and a translation ``t_j``;
the warp is

    p~_i = sum_j w_ij (R_j (p_i - n_j) + n_j + t_j)                                    (1)

and the loss ``L = l_arap L_arap + l_cd L_cd + l_lap L_lap`` (2) with weights 1.0 / 0.1 / 0.01.

One module per stage: :mod:`.config` (settings and profiles), :mod:`.so3` (rotations),
:mod:`.graph` (nodes, anchors, eq. (1)), :mod:`.loss` (eq. (2) and its gradient),
:mod:`.lbfgs` (the generic optimiser), :mod:`.solver` (the Adam and L-BFGS drivers),
:mod:`.pipeline` (:func:`register`), :mod:`.icp` (rigid baseline), :mod:`.alignment` (warp,
rigid or none).

Two named profiles (:data:`PROFILES`):

* ``released`` reproduces the authors' released code (docs/method.md#the-released-implementation):
  Adam, learning rate 0.001 with 0.999 decay, 300 steps, early stop below 1e-7, ``K_a = 4``,
  8-NN node graph with 1/d weights, anchor sigma 1.5 x 0.004 m, Chamfer on 1000 random points
  of each cloud per step, and a Laplacian term that is evaluated without gradient (so it never
  acts).
* ``default`` (= ``RegistrationConfig()``) is the same model solved quickly: the prior is
  represented by a fixed subsample during the optimisation (the warp is applied to all points
  once at the end), Chamfer correspondences come from KD-trees refreshed every outer step, each
  outer step runs a few L-BFGS iterations (:func:`tpvp.registration.lbfgs.lbfgs`) on a
  hand-written gradient (:meth:`EDLoss.value_and_grad`), and a first stage on a coarser graph
  supplies the starting transforms. Its Laplacian term acts (with gradient). See
  ``docs/registration.md`` for the measurements behind the choice.
"""

from .alignment import ALIGNMENTS, alignment_scores, choose_alignment, select_alignment
from .confidence import Confidence, registration_confidence, with_confidence
from .config import (PROFILES, ChecksConfig, GraphConfig, LossConfig, OptimiserConfig, RegistrationConfig,
                     get_profile)
from .graph import DeformationGraph, apply_warp, build_graph, voxel_nodes
from .icp import rigid_icp
from .loss import EDLoss
from .pipeline import register
from .result import RegistrationResult
from .so3 import so3_exp

__all__ = [
    "Confidence", "registration_confidence", "with_confidence",
    "RegistrationConfig",
    "GraphConfig",
    "LossConfig",
    "OptimiserConfig",
    "ChecksConfig",
    "RegistrationResult",
    "PROFILES",
    "get_profile",
    "register",
    "rigid_icp",
    "ALIGNMENTS",
    "alignment_scores",
    "choose_alignment",
    "select_alignment",
    "so3_exp",
    "DeformationGraph",
    "build_graph",
    "apply_warp",
    "voxel_nodes",
    "EDLoss",
]
