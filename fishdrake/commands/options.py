"""Argument groups more than one command shares (below every command module, so the
commands import it and never each other's registration)."""


def add_executor_arguments(parser):
    """``--workers`` and ``--scheduler``, for any command that runs batches on the executor
    (read them back with ``executor_from_args``)."""
    parser.add_argument("--workers", type=int, default=None,
                        help="local Dask worker processes (default: one per core; 0: in this process)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run on an existing Dask cluster: the address `dask scheduler` prints "
                             "(tcp://HOST:PORT, or tls://HOST:PORT with certificates in your Dask "
                             "configuration); its workers need fishdrake installed")
    parser.add_argument("--allow-plain-tcp", action="store_true",
                        help="accept a plain-TCP --scheduler off this machine (unauthenticated: anyone who can "
                             "reach it can run code on its workers); refused otherwise")
