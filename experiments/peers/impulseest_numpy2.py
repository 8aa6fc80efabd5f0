"""numpy-2 fixes for the `impulseest` package (version 1.0), kept in this study.

`impulseest` reshapes `u` and `y` to `(N, 1)` and then assigns `u[i]` (a
length-1 array) to a scalar element, which numpy 2 refuses ("setting an array
element with a sequence"). The two helpers below are the package's own
`create_Phi` and `create_Y` with the element index written out (`u[i, 0]`);
the same loops, so the package's speed is unchanged. Importing this module
installs them into the package.
"""
import sys

import impulseest  # noqa: F401  (loads impulseest.impulseest)
from numpy import zeros

_module = sys.modules["impulseest.impulseest"]


def create_Phi(u, n, N):
    Phi = zeros((n, N - n))
    for i in range(n):
        for j in range(N - n):
            Phi[i, j] = u[n + j - i, 0]
    return Phi


def create_Y(y, n, N):
    Y = zeros((N - n, 1))
    for i in range(N - n):
        Y[i, 0] = y[n + i, 0]
    return Y


_module.create_Phi = create_Phi
_module.create_Y = create_Y
