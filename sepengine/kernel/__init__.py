"""The compiled separation kernels (Jeyakumar & Nageswara Rao 2006, Sec. 2.4, eqs 16-20): arrays
in, arrays out, SI units and radians inside.  ``sepengine.separation`` is their public driver
(``simulate``, ``iter_simulate``, ``rhs``); nothing outside it and the tests should import from
here.

Modules, each importing only ``packing`` from this package (plus the model modules they inline:
``layout``, ``frames``, ``gravity``, ``integrator``):

* ``packing``    - the packed layouts (the scalar context ``_SC_*``, a case's constants ``_CX_*``,
  the attitude record ``_AT_*``, the scalar work vector ``_W_*``) and the per-case set-up
  (``_setup``, ``_pack_cx``, ``_case_constants``), shared by both kernels;
* ``scalar``     - the scalar kernel's right-hand side and RK4 step, spring models included;
* ``scalar_run`` - the scalar kernel's event-located loop (``_run_case``) and its batch entry
  points (``_run_batch``, ``_run_batch_serial``, ``_rhs_batch``); ``scalar_run`` also imports
  ``scalar``;
* ``lanes``      - the lane kernel: sixteen cases in lock-step, in SIMD code, for the paper,
  contact and plunger models (``run_lanes``, ``run_lanes_serial``, ``runs_on_lanes``).

The model modules (``frames``, ``gravity``, ``rigidbody``, ``springs``) stay the readable
reference that each kernel is pinned to (tests/engine/test_kernel_vs_modules.py, 1e-12).

Where a new spring model goes (a model code ``layout.SPRING_MODEL_<NAME>``, set by ``batch.pack``
from the case's ``springs.model``):

1. scalar kernel: one function ``_springs_<name>_w(t, w, yo, ao, cx)`` in ``scalar.py`` under
   ``# spring models``, returning the twelve body-axis forces and moments of its springs (the
   contract is written above those functions), and its branch in ``scalar._springs_w``, the one
   place the scalar kernel reads the model code.  A compression-driven model (every code above
   the paper's) has its releases located as events on ``scalar._compressions_w`` (L_free - the
   seat distance); a model whose compression is measured otherwise (``plunger``'s, along its
   housing axis: ``scalar._plunger_reach_w``) gives its own compression there, selected by the
   same code.  A force law beyond kappa c reads the spring's record in the curve block of ``cx``
   (``packing._n_cx_curves``: interval count, curve factor, housing, PCHIP intervals; the
   ``layout.S_CURVE_N`` columns on); ``scalar._curve_force_w`` evaluates a tabulated curve.
2. lane kernel: a prescribed-force model like the paper's is one function ``_springs_<name>(t,
   Y, C, ph, l)`` in ``lanes.py`` under ``# spring models`` and its branch in ``lanes._springs``;
   a compression-driven model (springs coupling the bodies) is a branch of ``lanes._rhs_c``
   (its geometry, force law and CBI sums as lane loops into the scratch rows ``S``, after both
   bodies' frames) and of ``lanes._compressions_c``, its events located per lane by
   ``lanes._run_group_c``; then its code in ``lanes.LANE_SPRING_MODELS``.  Until then its cases
   run on the scalar kernel (``runs_on_lanes`` decides, in ``separation``).
3. per-case constants it needs beyond the per-spring stiffness, free length and engaged flag:
   new ``_CX_*`` slots in ``packing.py`` (``_n_cx``, ``_pack_cx``), filled in ``_setup``; new
   per-spring inputs are ``layout.S_*`` columns.

Where a new kernel output goes: a new array in ``separation._run_chunked`` (allocated per batch,
sliced per chunk, passed to both kernels' batch entry points in the same position), written by
``scalar_run._run_case`` and ``lanes._run_group`` (and the two ``_run_batch*`` / ``run_lanes*``
signatures), a field of ``separation.BatchResult``; ``results.py`` turns it into named outputs.

Importing this package first refreshes numba's on-disk cache of the kernels (``_jitcache``):
the kernels call across files, and numba keys a cached function by its own file only.
"""

from __future__ import annotations

from .. import _jitcache

_jitcache.refresh()
