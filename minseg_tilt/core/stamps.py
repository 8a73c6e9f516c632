"""Whether a stream's header stamps can serve as its time axis."""

import numpy as np


def unusable_stamps(t: np.ndarray) -> str:
    """
    Return why the stamps ``t`` (s) cannot be a time axis, or '' when they can.

    Unusable: every stamp 0 (a driver that never sets them), all equal, or any stamp
    earlier than the one before it (running backwards); a time axis must grow.
    """
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return ''
    if not np.isfinite(t).all():
        return 'some are not finite'
    if not t.any():
        return 'every stamp is 0'
    if (t == t[0]).all():
        return f'every stamp is {t[0]:.9g} s'
    backwards = int(np.count_nonzero(np.diff(t) < 0))
    if backwards:
        return f'they run backwards {backwards} times'
    return ''
