"""Small helpers shared by the study scripts in this folder (run as ``python scripts/NAME.py``)."""
import math


def pop_option(argv, name, default):
    """(value of ``name VALUE`` in argv or ``default``, argv without the option)."""
    if name not in argv:
        return default, list(argv)
    k = argv.index(name)
    if k + 1 >= len(argv):
        raise SystemExit(f"{name} needs a value")
    return argv[k + 1], argv[:k] + argv[k + 2:]


def mean_and_se(values):
    """Mean and standard error of the mean (NaN for fewer than two values)."""
    n = len(values)
    mean = sum(values) / n
    se = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1) / n) if n > 1 else float("nan")
    return mean, se
