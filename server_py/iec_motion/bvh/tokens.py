"""The words of a BVH file: the token, number and count patterns, the channel names."""

from __future__ import annotations

import re

CANONICAL_CHANNELS = {
    c.lower(): c
    for c in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
}
#: A token: a run of anything but white space.
TOKEN = re.compile(r"\S+")
# What float() would accept, minus its extras (nan, inf, underscores, surrounding space).
# Possessive quantifiers (++, *+, ?+): a token is read once, left to right, with no
# backtracking, so refusing 30,000 digits and a stray letter costs microseconds (the
# ambiguous `[0-9]+\.?[0-9]*` tried every split of the digits: quadratic, 21 s).
NUMBER = re.compile(r"[+-]?+(?:[0-9]++(?:\.[0-9]*+)?+|\.[0-9]++)(?:[eE][+-]?+[0-9]++)?+\Z")
#: A count (frames, channels): at most 12 digits, so int() never meets a number long
#: enough to be slow (CPython's int() of n digits is quadratic) or over its digit limit.
INT = re.compile(r"\+?+[0-9]{1,12}+\Z")
