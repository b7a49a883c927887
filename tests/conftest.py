"""Test-session settings.

BLAS single-threaded, as Dask's nanny runs it in its workers (OMP/OPENBLAS/MKL_NUM_THREADS=1):
a multi-threaded BLAS orders its sums differently, so an optimizer's iterates in this process
and on a worker part in the last digits and end at different points inside the solver's
tolerance. With the same arithmetic on both sides the cluster and in-process results agree
to the last digit (test_sweep_distributed). Set before numpy is imported by any test module.
"""

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
