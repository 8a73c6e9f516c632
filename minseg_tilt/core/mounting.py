"""
How the IMU is mounted: sensor axes to MinSeg body axes (the lab's Task 9).

A remap is written as three signed sensor axes, one per body axis x, y, z: ``'x y z'`` is
the board as in the lab's Figure 3.2; ``'-y x z'`` means body x = −sensor y,
body y = sensor x, body z = sensor z. It must be a proper rotation (determinant +1): a
mirror would turn the gyro's rates the wrong way.
"""

import dataclasses

import numpy as np

AXES = ('x', 'y', 'z')


@dataclasses.dataclass(frozen=True)
class AxisRemap:
    """Signed permutation taking sensor-frame vectors to the body frame."""

    matrix: np.ndarray

    @classmethod
    def parse(cls, text: str) -> 'AxisRemap':
        """Parse ``'x y z'``-style text; raise ValueError saying what is wrong."""
        words = text.replace(',', ' ').split()
        if len(words) != 3:
            raise ValueError(f'axis_remap needs three signed axes like "x y z", got {text!r}')
        matrix = np.zeros((3, 3))
        for row, word in enumerate(words):
            sign = -1.0 if word.startswith('-') else 1.0
            axis = word.lstrip('+-').lower()
            if axis not in AXES:
                raise ValueError(f'axis_remap: {word!r} is not one of x, y, z with a sign')
            matrix[row, AXES.index(axis)] = sign
        if sorted(np.flatnonzero(matrix) % 3) != [0, 1, 2]:
            raise ValueError(f'axis_remap must use each of x, y, z once, got {text!r}')
        if round(np.linalg.det(matrix)) != 1:
            raise ValueError(f'axis_remap {text!r} is a mirror image, not a rotation; '
                             'flip the sign of one axis')
        return cls(matrix)
