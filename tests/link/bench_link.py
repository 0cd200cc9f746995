"""Codec cost on this machine (not a test): ``.venv/bin/python tests/link/bench_link.py``."""

import math
import timeit

import numpy as np

from repc_companion.link import codec
from repc_companion.link._mav import mavlink


def main(n=2000):
    iu = np.triu_indices(6)
    cov = np.full((6, 6), math.nan)
    np.fill_diagonal(cov, 0.01)
    diag_only = cov[iu].tolist()
    full = (np.eye(6) * 0.01 + 0.001)[iu].tolist()
    tx = mavlink.MAVLink(None, 1, 1)
    for name, tri, child in (("PX4 diag-only cov, BODY_FRD velocity", diag_only, 12),
                             ("full cov, LOCAL_NED velocity", full, 1)):
        buf = mavlink.MAVLink_odometry_message(
            1, 1, child, 1, 2, 3, [1, 0, 0, 0], 0.5, 0, 0, 0, 0, 0, tri, tri, 0, 3, 90).pack(tx)
        rx = mavlink.MAVLink(None)
        msg = rx.parse_char(buf)
        t_parse = min(timeit.repeat(lambda rx=rx, buf=buf: rx.parse_char(buf), number=n,
                                    repeat=5)) / n
        t_dec = min(timeit.repeat(lambda msg=msg: codec.decode(msg), number=n, repeat=5)) / n
        print(f"ODOMETRY ({name}): pymavlink parse {t_parse * 1e6:.1f} us, "
              f"codec.decode {t_dec * 1e6:.1f} us")
    t_enc = min(timeit.repeat(
        lambda: codec.encode_set_attitude_target([1, 0, 0, 0], 0.5, 1).pack(tx),
        number=n, repeat=5)) / n
    print(f"SET_ATTITUDE_TARGET encode + pack: {t_enc * 1e6:.1f} us")


if __name__ == "__main__":
    main()
