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

# The suite may run under nohup (SIGHUP ignored) or as a shell's background job (SIGINT
# ignored), and its children inherit that. The commands leave an ignored stop signal ignored
# (fishdrake.hardware.shutdown.StopSignals), so the tests that send one would see nothing
# happen: give the stop signals the actions a user at a terminal has. (The tests of the
# ignored case set it themselves.)
import signal as _signal

for _signum, _action in ((_signal.SIGHUP, _signal.SIG_DFL), (_signal.SIGTERM, _signal.SIG_DFL),
                         (_signal.SIGINT, _signal.default_int_handler)):
    if _signal.getsignal(_signum) == _signal.SIG_IGN:
        _signal.signal(_signum, _action)
