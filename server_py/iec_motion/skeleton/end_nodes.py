"""The five end nodes of a humanoid (head, hands, feet), pelvis, chest and hips, found
from the topology and the animated positions, and the body size Laban features use."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgument
from ..motion import Motion
from .bones import bones, diameters, lengths_from_positions, sample_positions
from .memo import recall, remember

#: A child subtree whose longest bone chain from its parent joint is less than this
#: fraction of the body's span (see _Tree.span) is a detail (fingers, toes, eyes, a hand's
#: end bone), not one of the five chains. Both are sums of bone lengths, so no pose, crouch
#: or place in the world changes the verdict. On the test rigs (CMU mb/max/daz with
#: fingers, FAIR, the quirk files) five chains remain for any fraction in 0.063-0.115;
#: this sits in the middle (by ratio) of that range.
MINOR_REACH = 0.085


class EndNodeError(InvalidArgument):
    """The skeleton does not have the five chains of a humanoid."""


# ----------------------------------------------------------------------- end nodes


@dataclass(frozen=True)
class EndNodes:
    """Joint indices of the five end nodes and the joints the body frame is built from."""

    pelvis: int
    chest: int
    head: int
    left_hand: int
    right_hand: int
    left_foot: int
    right_foot: int
    left_hip: int  # the first joint of the leg that is away from the pelvis
    right_hip: int

    @property
    def nodes(self) -> tuple[int, int, int, int, int]:
        """The five end nodes: head, left hand, right hand, left foot, right foot."""
        return (self.head, self.left_hand, self.right_hand, self.left_foot, self.right_foot)

    def names(self, joint_names: list[str] | Motion) -> dict[str, str]:
        names = joint_names.joint_names if isinstance(joint_names, Motion) else joint_names
        keys = (
            "pelvis", "chest", "head", "left_hand", "right_hand",
            "left_foot", "right_foot", "left_hip", "right_hip",
        )  # fmt: skip
        return {k: names[getattr(self, k)] for k in keys}


_LEFT_WORD = re.compile(r"left", re.IGNORECASE)
_RIGHT_WORD = re.compile(r"right", re.IGNORECASE)
# "lThigh", "LHipJoint", "mixamorig:LThumb", "hand_L", "hand.l": a lone l/L, cased
# so that "lowerback" and "LowerBack" do not count.
_LEFT_LETTER = re.compile(r"(?:^|[:_.\- ])[lL](?=[A-Z_.\-\d ])|[_.\- ][lL]$")
_RIGHT_LETTER = re.compile(r"(?:^|[:_.\- ])[rR](?=[A-Z_.\-\d ])|[_.\- ][rR]$")
_FOOT = re.compile(r"foot|ankle", re.IGNORECASE)
_TOE = re.compile(r"toe", re.IGNORECASE)
_HAND = re.compile(r"hand|wrist", re.IGNORECASE)
_FINGER = re.compile(r"finger|thumb|index|middle|ring|pinky|end", re.IGNORECASE)
_HEAD = re.compile(r"head", re.IGNORECASE)


def name_side(name: str) -> int:
    """+1 if a joint name says left, -1 right, 0 neither (or both)."""
    left = bool(_LEFT_WORD.search(name) or _LEFT_LETTER.search(name))
    right = bool(_RIGHT_WORD.search(name) or _RIGHT_LETTER.search(name))
    return int(left) - int(right)


@dataclass(frozen=True)
class _Tree:
    """A skeleton's topology with its animated geometry (sampled frames)."""

    names: list[str]
    parents: np.ndarray
    is_end_site: np.ndarray
    positions: np.ndarray  # (S, J, 3)
    lengths: np.ndarray  # (J,) bone lengths
    children: list[list[int]]
    subtree: list[list[int]]  # each joint and all below it
    size: float  # median over frames of the character's diameter: the body's size
    reach: np.ndarray  # (J,) longest bone chain from each joint's parent through it
    span: float  # the longest bone chain between two joints of the character

    @classmethod
    def of(
        cls,
        names: list[str],
        parents: np.ndarray,
        is_end_site: np.ndarray,
        positions: np.ndarray,
        lengths: np.ndarray,
        root: int,
    ) -> _Tree:
        """The tree, its size measured over `root` and the joints below it (the
        character: joints above it, static references, are no part of the body)."""
        parents = np.asarray(parents, dtype=np.int64)
        n = len(parents)
        children: list[list[int]] = [[] for _ in range(n)]
        for j, p in enumerate(parents):
            if p >= 0:
                children[int(p)].append(j)
        subtree: list[list[int]] = [[j] for j in range(n)]
        for j in range(n - 1, -1, -1):  # parents come before children
            for c in children[j]:
                subtree[j].extend(subtree[c])
        positions = np.asarray(positions, dtype=np.float64)
        lengths = np.asarray(lengths, dtype=np.float64)
        body = diameters(positions[:, subtree[root]]) if len(positions) else np.zeros(1)
        reach, span = _chain_reach(children, lengths, subtree[root])
        return cls(
            list(names),
            parents,
            np.asarray(is_end_site, dtype=bool),
            positions,
            lengths,
            children,
            subtree,
            float(np.median(body)),
            reach,
            span,
        )

    def path(self, j: int) -> list[int]:
        """Root first, ending at j."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out[::-1]

    def chain(self, leaf: int, start: int) -> list[int]:
        """The joints below `start` down to `leaf`."""
        p = self.path(leaf)
        return p[p.index(start) + 1 :]

    def chain_length(self, leaf: int, start: int) -> float:
        return float(self.lengths[self.chain(leaf, start)].sum())

    def distance(self, a: int, b: int) -> float:
        """Median distance of two joints over the frames."""
        return float(np.median(np.linalg.norm(self.positions[:, a] - self.positions[:, b], axis=1)))


def _chain_reach(
    children: list[list[int]], lengths: np.ndarray, body: list[int]
) -> tuple[np.ndarray, float]:
    """((J,) each joint's bone plus the longest bone chain below it, the longest chain
    between two joints of `body`) from bone lengths alone. A measured body extent shrinks
    when the legs bend or the arms fold, and a fingered hand then looks like a limb; bone
    lengths are the same in every frame (they come from the animation's translations, or
    from median distances for a client that only has positions, so rigs whose OFFSETs are
    zero still have them)."""
    n = len(children)
    depth = np.zeros(n)  # the longest chain from each joint down to a joint below it
    span = 0.0
    members = set(body)
    for j in range(n - 1, -1, -1):  # parents come before children
        down = sorted((lengths[c] + depth[c] for c in children[j]), reverse=True)
        if down:
            depth[j] = down[0]
        if j in members:
            span = max(span, float(sum(down[:2])))
    return lengths + depth, span


def _limb_leaves(tree: _Tree, root: int) -> list[int]:
    """The tips of the chains that remain when minor subtrees are pruned."""
    kept = [
        [c for c in tree.children[j] if tree.reach[c] >= MINOR_REACH * tree.span]
        for j in range(len(tree.parents))
    ]
    leaves: list[int] = []
    stack = [root]
    while stack:
        j = stack.pop()
        if kept[j]:
            stack.extend(reversed(kept[j]))
        else:
            leaves.append(j)
    return leaves


def _lca(tree: _Tree, group: list[int]) -> int:
    common = tree.path(group[0])
    for leaf in group[1:]:
        other = tree.path(leaf)
        k = 0
        while k < min(len(common), len(other)) and common[k] == other[k]:
            k += 1
        common = common[:k]
    return common[-1]


def _split_body(
    tree: _Tree, leaves: list[int], pelvis: int, what: str
) -> tuple[list[int], list[int], int]:
    """(upper three tips, two leg tips, chest) of the five chains leaving the pelvis."""
    branches: dict[int, list[int]] = {}
    for leaf in leaves:
        path = tree.path(leaf)
        branches.setdefault(path[path.index(pelvis) + 1], []).append(leaf)
    upper = next((g for g in branches.values() if len(g) == 3), None)
    if upper is not None:
        return upper, [leaf for leaf in leaves if leaf not in upper], _lca(tree, upper)
    if len(branches) != 5:
        raise EndNodeError(
            f"{what}: cannot tell the upper body from the legs "
            f"(chains split {sorted(len(g) for g in branches.values())} at the pelvis)"
        )
    # All five chains leave one joint: the legs are the two tips farthest from the
    # tip that is nearest to the pelvis by chain (the head), measured over the frames.
    head = min(leaves, key=lambda leaf: tree.chain_length(leaf, pelvis))
    others = sorted(
        (leaf for leaf in leaves if leaf != head), key=lambda leaf: tree.distance(leaf, head)
    )
    return [head, *others[:2]], others[2:], pelvis


def unit_vectors(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-12, v / np.maximum(n, 1e-12), 0.0)


def _ankle(tree: _Tree, leaf: int, pelvis: int, up: np.ndarray) -> int:
    """A leg's ankle: a joint named foot/ankle (not toe), else the end of the last leg
    bone that runs along the body's up direction in most frames (the toe bone turns
    forward)."""
    joints = tree.chain(leaf, pelvis)
    named = [j for j in joints if _FOOT.search(tree.names[j]) and not _TOE.search(tree.names[j])]
    if named:
        return named[-1]
    best = joints[-1]
    for j in joints:
        if tree.lengths[j] <= 0.02 * tree.size:
            continue
        bone = unit_vectors(tree.positions[:, j] - tree.positions[:, int(tree.parents[j])])
        if float(np.median(np.abs(np.sum(bone * up, axis=-1)))) >= 0.7:
            best = j
    return best


def _knees_forward(tree: _Tree, legs: list[int], pelvis: int, ankles: dict[int, int]) -> np.ndarray:
    """(S, 3) forward from the knees, for feet without toes: a knee bends forward, so it
    lies in front of the line from its hip to its ankle."""
    p = tree.positions
    out = np.zeros((len(p), 3))
    for leaf in legs:
        a = ankles[leaf]
        chain = tree.chain(a, pelvis)
        if len(chain) < 3:
            continue
        hip = chain[0]
        line = unit_vectors(p[:, a] - p[:, hip])
        best, offset = None, 0.0
        for j in chain[1:-1]:
            v = p[:, j] - p[:, hip]
            v = v - np.sum(v * line, axis=-1, keepdims=True) * line
            size = float(np.median(np.linalg.norm(v, axis=-1)))
            if best is None or size > offset:
                best, offset = v, size
        if best is not None:
            out += best
    return out


def _hand(tree: _Tree, leaf: int, chest: int) -> int:
    joints = tree.chain(leaf, chest)
    named = [j for j in joints if _HAND.search(tree.names[j]) and not _FINGER.search(tree.names[j])]
    return named[-1] if named else leaf


def _head(tree: _Tree, leaf: int, chest: int) -> int:
    # The head bone can be shorter than the minor-subtree threshold (the retargeted CMU
    # rig ends in a 7 % head with a zero End Site), so the hint also looks below the tip.
    joints = tree.chain(leaf, chest) + sorted(tree.subtree[leaf])[1:]
    named = [j for j in joints if _HEAD.search(tree.names[j]) and not tree.is_end_site[j]]
    return named[0] if named else leaf


def _hip(tree: _Tree, leaf: int, pelvis: int) -> int:
    for j in tree.chain(leaf, pelvis):
        if tree.distance(j, pelvis) > 0.02 * tree.size:
            return j
    return tree.chain(leaf, pelvis)[0]


def _left_right(
    tree: _Tree, pair: list[int], start: int, left_dir: np.ndarray, what: str
) -> tuple[int, int]:
    """(left, right) of two chains leaving `start`: the names when they agree, else the
    side of the body each lies on in most frames."""
    a, b = pair
    va = int(np.sign(sum(name_side(tree.names[j]) for j in tree.chain(a, start))))
    vb = int(np.sign(sum(name_side(tree.names[j]) for j in tree.chain(b, start))))
    if va != vb and va != 0 and vb != 0:
        return (a, b) if va > vb else (b, a)
    side = np.sum((tree.positions[:, a] - tree.positions[:, b]) * left_dir, axis=-1)
    valid = np.linalg.norm(left_dir, axis=-1) > 1e-9
    if not valid.any() or not np.any(side[valid] != 0):
        raise EndNodeError(
            f"{what}: joint names do not say left from right and the feet never point "
            "forward to tell them apart"
        )
    return (a, b) if float(np.median(side[valid])) > 0 else (b, a)


def moving_root(parents: np.ndarray, is_end_site: np.ndarray, positions: np.ndarray) -> int:
    """The effective root as world positions (S, J, 3) alone show it (a client that has
    no channels): from the root down, past joints that stay in one place while a child's
    subtree moves (their only child, or the only moving one), as bones.effective_root
    does with channels."""
    parents = np.asarray(parents, dtype=np.int64)
    p = np.asarray(positions, dtype=np.float64)
    roots = np.flatnonzero(parents < 0)
    if len(roots) == 0 or len(p) < 2:
        return int(roots[0]) if len(roots) else 0
    scale = float(np.abs(p).max()) + 1.0
    still = np.ptp(p, axis=0).max(axis=1) <= 1e-6 * scale
    moves = ~still
    for j in range(len(parents) - 1, -1, -1):
        if parents[j] >= 0 and moves[j]:
            moves[parents[j]] = True
    j = int(roots[0])
    while still[j]:
        kids = [int(c) for c in np.flatnonzero(parents == j) if not is_end_site[c]]
        live = [c for c in kids if moves[c]]
        if len(live) != 1:
            break
        j = live[0]
    return j


def end_nodes_from_positions(
    names: list[str],
    parents: np.ndarray,
    is_end_site: np.ndarray,
    positions: np.ndarray,
    lengths: np.ndarray | None = None,
    *,
    root: int | None = None,
    what: str = "the skeleton",
) -> EndNodes:
    """The five end nodes of a humanoid from its topology and its animated positions.

    The skeleton is pruned of minor subtrees (a child whose longest bone chain is less than
    8.5 % of the body's longest chain of bones, MINOR_REACH: from bone lengths, so the pose
    does not matter); what is left has five leaves. Their lowest
    common ancestor is the pelvis; at the pelvis they split into the upper body (three:
    their common ancestor is the chest) and two legs. Of the upper three, the head is the
    tip with the shortest chain from the chest. Names decide left from right when they
    agree (Left*/l*/*_L...), else geometry does: left is up x forward, with up from the
    pelvis to the head and forward from heel to toe, frame by frame. Hands are the chain
    tips (a joint named hand/wrist wins); a foot is the ankle (see _ankle).
    positions: (S, J, 3) over some frames; lengths: bone lengths (median distances from
    the positions if None); root: the effective root (moving_root if None): sizes are
    measured over it and the joints below it.
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    if n < 6:
        raise EndNodeError(f"{what} has {n} joints; a humanoid needs at least six")
    positions = np.asarray(positions, dtype=np.float64)
    if lengths is None:
        lengths = lengths_from_positions(parents, positions)
    roots = np.flatnonzero(parents < 0)
    if len(roots) != 1:
        raise EndNodeError(f"{what} has {len(roots)} root joints; use one skeleton")
    if root is None:
        root = moving_root(parents, is_end_site, positions)
    tree = _Tree.of(names, parents, is_end_site, positions, lengths, int(root))
    if not (tree.size > 0 and tree.span > 0):
        raise EndNodeError(f"{what} has no extent: every joint sits in one place")
    leaves = _limb_leaves(tree, int(root))
    if len(leaves) != 5:
        found = [tree.names[j] for j in leaves]
        raise EndNodeError(
            f"{what}: expected five limb chains (head, two arms, two legs), "
            f"found {len(leaves)} ending at {found}"
        )
    pelvis = _lca(tree, leaves)
    upper, legs, chest = _split_body(tree, leaves, pelvis, what)
    head_tip = min(upper, key=lambda leaf: tree.chain_length(leaf, chest))
    arms = [leaf for leaf in upper if leaf != head_tip]
    p = tree.positions
    up = unit_vectors(p[:, head_tip] - p[:, pelvis])  # (S, 3) per frame
    ankles = {leaf: _ankle(tree, leaf, pelvis, up) for leaf in legs}
    forward = np.zeros_like(up)
    for a in ankles.values():
        # heel to toe: the ankle to the farthest joint below it
        below = tree.subtree[a]
        d = np.linalg.norm(p[:, below] - p[:, a, None], axis=-1)
        tip = below[int(np.argmax(np.median(d, axis=0)))]
        forward += p[:, tip] - p[:, a]
    if float(np.median(np.linalg.norm(forward, axis=-1))) < 1e-3 * tree.size:
        forward = _knees_forward(tree, legs, pelvis, ankles)
    forward -= np.sum(forward * up, axis=-1, keepdims=True) * up
    left_dir = np.cross(up, forward)
    left_leg, right_leg = _left_right(tree, legs, pelvis, left_dir, what)
    left_arm, right_arm = _left_right(tree, arms, chest, left_dir, what)
    return EndNodes(
        pelvis=pelvis,
        chest=chest,
        head=_head(tree, head_tip, chest),
        left_hand=_hand(tree, left_arm, chest),
        right_hand=_hand(tree, right_arm, chest),
        left_foot=ankles[left_leg],
        right_foot=ankles[right_leg],
        left_hip=_hip(tree, left_leg, pelvis),
        right_hip=_hip(tree, right_leg, pelvis),
    )


def end_nodes(motion: Motion) -> EndNodes:
    """The end nodes of a motion's animated skeleton (raises EndNodeError); cached."""
    cached = recall(motion, "nodes")
    if isinstance(cached, EndNodeError):
        raise cached
    if cached is not None:
        return cached
    b = bones(motion)
    try:
        if motion.num_frames == 0:
            raise EndNodeError(f"{motion.name!r} has no frames")
        found: EndNodes | EndNodeError = end_nodes_from_positions(
            motion.joint_names,
            motion.parents,
            motion.is_end_site,
            sample_positions(motion),
            b.lengths,
            root=b.root,
            what=repr(motion.name),
        )
    except EndNodeError as exc:
        found = exc
    remember(motion, "nodes", found)
    if isinstance(found, EndNodeError):
        raise found
    return found


#: body_size takes this percentile over frames: the frames where legs and spine are
#: nearly straight, so that the size hardly depends on how much a clip crouches.
BODY_SIZE_PERCENTILE = 90.0


def body_size(positions: np.ndarray, nodes: EndNodes) -> float:
    """The length Laban features are measured in: the hip midpoint to the head node plus
    the mean hip-to-ankle distance, each the 90th percentile over the frames (so legs
    and back nearly straight). Built from the five anatomical nodes rather than the
    skeleton's extent or its bone chains, so it does not depend on how a rig divides the
    spine or what it adds above the head or below the ankles; from world positions, so
    neither OFFSET lines nor frame conventions change it (about 0.85 of the standing
    height)."""
    p = np.asarray(positions, dtype=np.float64)
    hips = 0.5 * (p[:, nodes.left_hip] + p[:, nodes.right_hip])
    trunk = np.linalg.norm(p[:, nodes.head] - hips, axis=-1)
    legs = 0.5 * (
        np.linalg.norm(p[:, nodes.left_hip] - p[:, nodes.left_foot], axis=-1)
        + np.linalg.norm(p[:, nodes.right_hip] - p[:, nodes.right_foot], axis=-1)
    )
    q = BODY_SIZE_PERCENTILE
    size = float(np.percentile(trunk, q) + np.percentile(legs, q)) if len(p) else 0.0
    if not size > 0:
        raise EndNodeError("the skeleton has no size: head, hips and feet coincide")
    return size


def motion_body_size(motion: Motion, nodes: EndNodes) -> float:
    """body_size of a motion's sampled frames; cached per motion."""
    key = f"size{nodes.nodes}{nodes.left_hip}{nodes.right_hip}"
    cached = recall(motion, key)
    if cached is None:
        cached = body_size(sample_positions(motion), nodes)
        remember(motion, key, cached)
    return float(cached)
