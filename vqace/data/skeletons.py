"""Skeleton naming conventions of BVH exporters, and their map onto the 21 MANO-order hand keypoints.

A convention names, for each hand side, the wrist joint and three joints per finger; the fingertip is the finger's
``End Site`` (or a named tip joint, as Mixamo's ``RightHandIndex4``). The metacarpal joints some exporters add
(Rokoko's ``RightInHandIndex``, Newton's ``RightFinger2Metacarpal``) lie between the wrist and the finger's first
keypoint and are not keypoints themselves.

MANO order: 0 wrist; thumb 1-4 (CMC, MCP, IP, tip); index 5-8; middle 9-12; ring 13-16; pinky 17-20. For the four
long fingers the three joints are MCP, PIP, DIP; for the thumb CMC, MCP, IP.

Names are compared case-insensitively after dropping a namespace prefix up to the last ``:`` (``mixamorig:``).

Skeletons of other exporters are recognised from finger names and chain structure (:func:`match_anatomical`:
``R_Index_MCP``, ``RIGHT_THUMB_CMC``, ``index_01_r``, ``LeftHandLittle2``, FE/AA twins, a wrist as the root, ...);
anything else is read through a skeleton map (:func:`load_skeleton_map`, ``--skeleton-map FILE.json``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from vqace.data.recording import MANO_NAMES, NUM_KEYPOINTS
from vqace.errors import BVHError

SIDES: tuple[str, ...] = ("right", "left")
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")


@dataclass(frozen=True)
class Convention:
    """One exporter's joint names. ``{s}`` in a name is replaced by the side token (``sides[side]``).

    Attributes:
        name: key in :data:`CONVENTIONS`.
        description: the exporters that write it.
        sides: side ("right"/"left") -> the token the names carry ("Right", "r").
        wrist: candidate names of the wrist joint.
        chains: finger -> three slots (MCP/PIP/DIP; thumb CMC/MCP/IP), each a tuple of candidate names.
        tips: finger -> candidate names of a tip joint below the third slot (else its End Site is the tip).
        extras: names whose presence makes this convention the better match (metacarpals, tips).
    """

    name: str
    description: str
    sides: dict[str, str]
    wrist: tuple[str, ...]
    chains: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]]
    tips: dict[str, tuple[str, ...]]
    extras: tuple[str, ...] = ()


def _hand_finger_chain(finger: str) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    cap = finger.capitalize()
    return ((f"{{s}}Hand{cap}1",), (f"{{s}}Hand{cap}2",), (f"{{s}}Hand{cap}3",))


_ROKOKO_STUDIO = Convention(
    name="rokoko_studio",
    description="Rokoko Studio / Perception Neuron: RightHand, RightHandIndex1..3, optional RightInHandIndex",
    sides={"right": "Right", "left": "Left"},
    wrist=("{s}Hand",),
    chains={f: _hand_finger_chain(f) for f in FINGERS},
    tips={},
    extras=tuple(f"{{s}}InHand{f.capitalize()}" for f in FINGERS[1:]),
)

_MIXAMO = Convention(
    name="mixamo",
    description="Mixamo (optionally 'mixamorig:'-prefixed): RightHand, RightHandIndex1..3, tip joint RightHandIndex4",
    sides={"right": "Right", "left": "Left"},
    wrist=("{s}Hand",),
    chains={f: _hand_finger_chain(f) for f in FINGERS},
    tips={f: (f"{{s}}Hand{f.capitalize()}4",) for f in FINGERS},
    extras=tuple(f"{{s}}Hand{f.capitalize()}4" for f in FINGERS),
)


def _newton_chain(finger: str):
    k = FINGERS.index(finger) + 1
    if finger == "thumb":
        return ((f"{{s}}Finger{k}Metacarpal",), (f"{{s}}Finger{k}Proximal",), (f"{{s}}Finger{k}Distal",))
    return (
        (f"{{s}}Finger{k}Proximal",),
        (f"{{s}}Finger{k}Medial", f"{{s}}Finger{k}Intermediate"),
        (f"{{s}}Finger{k}Distal",),
    )


_ROKOKO_NEWTON = Convention(
    name="rokoko_newton",
    description="Rokoko Newton: RightFinger1Metacarpal/Proximal/Distal (thumb), "
    "RightFinger2..5Metacarpal/Proximal/Medial/Distal, optional RightFinger<k>Tip",
    sides={"right": "Right", "left": "Left"},
    wrist=("{s}Hand",),
    chains={f: _newton_chain(f) for f in FINGERS},
    tips={f: (f"{{s}}Finger{FINGERS.index(f) + 1}Tip",) for f in FINGERS},
    extras=tuple(f"{{s}}Finger{k}Metacarpal" for k in range(2, 6)),
)

_LEAP_NAMES = {"thumb": ("Thumb",), "index": ("Index",), "middle": ("Mid", "Middle"), "ring": ("Ring",),
               "pinky": ("Pinky", "Little")}  # fmt: skip

_LEAP = Convention(
    name="leap",
    description="Leap Motion (jestPlay and similar exporters): rHand, rThumb1..3, rIndex1..3, rMid1..3, rRing1..3, "
    "rPinky1..3; left hand lHand, lIndex1..",
    sides={"right": "r", "left": "l"},
    wrist=("{s}Hand",),
    chains={f: tuple(tuple(f"{{s}}{n}{i}" for n in _LEAP_NAMES[f]) for i in (1, 2, 3)) for f in FINGERS},
    tips={},
)

#: Every supported convention, by name, in detection order (the first of equally good matches wins).
CONVENTIONS: dict[str, Convention] = {c.name: c for c in (_ROKOKO_STUDIO, _MIXAMO, _ROKOKO_NEWTON, _LEAP)}


@dataclass(frozen=True)
class HandMap:
    """Where one hand's 21 MANO keypoints live in a skeleton.

    Attributes:
        convention: the convention's name.
        side: "right" or "left".
        keypoints: 21 joint indices (End Sites included) into the skeleton, MANO order.
        names: the 21 joint names as written in the file ("<joint>/End Site" for an End Site).
        side_known: False when the names carry no side (a one-hand skeleton): it is read as either hand.
    """

    convention: str
    side: str
    keypoints: tuple[int, ...]
    names: tuple[str, ...]
    side_known: bool = True

    @property
    def wrist(self) -> int:
        return self.keypoints[0]


def normalise_name(name: str) -> str:
    """Drop a namespace prefix (``mixamorig:RightHand`` -> ``righthand``) and case."""
    return name.rsplit(":", 1)[-1].strip().lower()


class _Skeleton:
    """Name lookups over a joint list: names (End Sites as ``None``), parent indices."""

    def __init__(self, names: Sequence[str | None], parents: Sequence[int]):
        self.names = list(names)
        self.parents = list(parents)
        self.index: dict[str, int] = {}
        for i, n in enumerate(self.names):
            if n is not None:
                self.index.setdefault(normalise_name(n), i)
        self.children: list[list[int]] = [[] for _ in self.names]
        for i, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(i)

    def find(self, candidates: Sequence[str], token: str) -> int | None:
        for c in candidates:
            i = self.index.get(normalise_name(c.format(s=token)))
            if i is not None:
                return i
        return None

    def is_below(self, child: int, ancestor: int) -> bool:
        p = self.parents[child]
        while p >= 0:
            if p == ancestor:
                return True
            p = self.parents[p]
        return False

    def label(self, i: int) -> str:
        n = self.names[i]
        return n if n is not None else f"{self.names[self.parents[i]]}/End Site"


def _match_side(sk: _Skeleton, conv: Convention, side: str, where: str) -> tuple[HandMap | None, list[str]]:
    """Map one side; returns (map or None, the required names that are missing)."""
    token = conv.sides[side]
    missing: list[str] = []
    wrist = sk.find(conv.wrist, token)
    if wrist is None:
        missing.append(conv.wrist[0].format(s=token))
    slots: dict[str, list[int]] = {}
    for finger in FINGERS:
        slots[finger] = []
        for cands in conv.chains[finger]:
            i = sk.find(cands, token)
            if i is None:
                missing.append(cands[0].format(s=token))
            else:
                slots[finger].append(i)
    if missing:
        return None, missing
    kp = [wrist]
    for finger in FINGERS:
        chain = slots[finger]
        prev = wrist
        for i in chain:
            if not sk.is_below(i, prev):
                raise BVHError(
                    f"{where}: {conv.name} skeleton: joint {sk.label(i)!r} is not below {sk.label(prev)!r}"
                )
            prev = i
        kp.extend(chain)
        kp.append(_tip(sk, conv, finger, token, chain[-1], where))
    assert len(kp) == NUM_KEYPOINTS
    return HandMap(conv.name, side, tuple(kp), tuple(sk.label(i) for i in kp)), []


def _tip(sk: _Skeleton, conv: Convention, finger: str, token: str, last: int, where: str) -> int:
    tip = sk.find(conv.tips.get(finger, ()), token)
    if tip is not None and sk.is_below(tip, last):
        return tip
    kids = sk.children[last]
    ends = [c for c in kids if sk.names[c] is None]
    if ends:
        return ends[0]
    if len(kids) == 1:
        return kids[0]
    raise BVHError(f"{where}: {conv.name} skeleton: {sk.label(last)!r} has no End Site for the {finger} tip")


def find_hands(
    names: Sequence[str | None],
    parents: Sequence[int],
    *,
    convention: str | None = None,
    where: str = "<bvh>",
    skeleton_map: SkeletonMap | None = None,
) -> dict[str, HandMap]:
    """Detect the skeleton convention and map each hand present onto 21 MANO keypoints.

    The four named conventions are tried first, then the anatomical naming (:func:`match_anatomical`).

    Args:
        names: joint names in file order, ``None`` for an End Site.
        parents: parent index of each joint (-1 for a root).
        convention: a key of :data:`CONVENTIONS` (or ``"anatomical"``) to force, or None to detect.
        where: the file, for error messages.
        skeleton_map: a user's joint -> keypoint map (:func:`load_skeleton_map`); used instead of any detection.

    Returns:
        side -> :class:`HandMap` for every hand found (one convention for all of them).

    Raises:
        BVHError: unknown convention name; no convention matches (the message lists the joints found and points
            to ``--skeleton-map``); a skeleton map that does not fit the file.
    """
    sk = _Skeleton(names, parents)
    if skeleton_map is not None:
        return skeleton_map.apply(sk, where)
    if convention is not None:
        if convention == ANATOMICAL:
            found = match_anatomical(sk, where)
            if found:
                return found
            raise BVHError(f"{where}: no hand skeleton with anatomical finger names found (finger words thumb, "
                           f"index, middle, ring, pinky/little and a chain per finger); give --skeleton-map FILE.json")
        if convention not in CONVENTIONS:
            raise BVHError(f"{where}: unknown skeleton convention {convention!r}; known: "
                           f"{', '.join([*CONVENTIONS, ANATOMICAL])}")
        candidates = [CONVENTIONS[convention]]
    else:
        candidates = list(CONVENTIONS.values())
    prefixed = any(n is not None and ":" in n and n.lower().startswith("mixamorig") for n in names)

    best: tuple[int, dict[str, HandMap], Convention] | None = None
    closest: tuple[int, str, list[str]] | None = None  # fewest missing names, for the error message
    for conv in candidates:
        found: dict[str, HandMap] = {}
        for side in SIDES:
            hmap, missing = _match_side(sk, conv, side, where)
            if hmap is not None:
                found[side] = hmap
            elif closest is None or len(missing) < closest[0]:
                closest = (len(missing), f"{conv.name} {side}", missing)
        if not found:
            continue
        score = sum(sk.find((e,), conv.sides[s]) is not None for e in conv.extras for s in found)
        if conv.name == "mixamo" and prefixed:
            score += 100
        if best is None or score > best[0]:
            best = (score, found, conv)
    if best is None and convention is None:
        found = match_anatomical(sk, where)
        if found:
            return found
    if best is None:
        joints = [n for n in names if n is not None]
        shown = ", ".join(joints[:80]) + (f", ... ({len(joints) - 80} more)" if len(joints) > 80 else "")
        tried = convention or ", ".join([*CONVENTIONS, ANATOMICAL])
        hint = ""
        if closest is not None and closest[0] <= 8:
            hint = f"; closest: {closest[1]}, missing {', '.join(closest[2])}"
        raise BVHError(f"{where}: no hand skeleton found (tried {tried}){hint}; joints found: {shown}; "
                       "map the joints with --skeleton-map FILE.json (docs/data.md, 'Skeleton maps')")
    return best[1]


# ----------------------------------------------------------------------------------- anatomical names, by structure
#: The convention name of skeletons recognised by :func:`match_anatomical`.
ANATOMICAL = "anatomical"
_FINGER_WORDS = (("thumb", "thumb"), ("index", "index"), ("middle", "middle"), ("mid", "middle"), ("ring", "ring"),
                 ("pinky", "pinky"), ("pinkie", "pinky"), ("little", "pinky"))  # fmt: skip
_FINGER_RE = re.compile("|".join(w for w, _ in _FINGER_WORDS))
_FINGER_OF = dict(_FINGER_WORDS)
#: Slot words after the finger word -> slot (0, 1, 2 = the three joints, 3 = tip; the thumb's CMC, MCP, IP).
_SLOT_RE = re.compile(r"cmc|mcp|pip|dip|tip|ip|metacarpal|proximal|intermediate|medial|distal")
_THUMB_SLOTS = {"cmc": 0, "metacarpal": 0, "mcp": 1, "proximal": 1, "ip": 2, "distal": 2, "tip": 3}
_FINGER_SLOTS = {"mcp": 0, "proximal": 0, "pip": 1, "intermediate": 1, "medial": 1, "dip": 2, "distal": 2, "tip": 3}
_META_WORDS = ("metacarpal", "meta", "carpal", "inhand", "palm")
_TIP_WORDS = ("tip", "end", "nub", "top")
_RIGHT = {"r", "right", "rt"}
_LEFT = {"l", "left", "lt"}
_CAMEL = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def _tokens(name: str) -> list[str]:
    return [t.lower() for part in re.split(r"[^A-Za-z0-9]+", name) for t in _CAMEL.findall(part)]


def _side_of(name: str, before_finger: str) -> str | None:
    toks = set(_tokens(name))
    if toks & _RIGHT and not toks & _LEFT:
        return "right"
    if toks & _LEFT and not toks & _RIGHT:
        return "left"
    head = re.sub(r"[^a-z]", "", before_finger)
    for side, words in (("right", ("right", "rhand", "rt")), ("left", ("left", "lhand", "lt"))):
        if head in ("r", "l") and head == side[0] or any(head.startswith(w) for w in words):
            return side
    return None


@dataclass(frozen=True)
class _Named:
    index: int
    finger: str | None
    side: str | None
    slot_word: str | None
    rest: str  # the name after the finger word, lower case


def _classify(sk: _Skeleton, i: int) -> _Named:
    raw = sk.names[i] or ""
    name = raw.rsplit(":", 1)[-1].strip()
    low = name.lower()
    m = _FINGER_RE.search(low)
    if m is None:
        return _Named(i, None, _side_of(name, low), None, "")
    rest = low[m.end():]
    slot = _SLOT_RE.search(rest)
    return _Named(i, _FINGER_OF[m.group(0)], _side_of(name, low[: m.start()]), slot.group(0) if slot else None, rest)


def _depth(sk: _Skeleton, i: int) -> int:
    d = 0
    while sk.parents[i] >= 0:
        i, d = sk.parents[i], d + 1
    return d


def _by_slot_words(finger: str, joints: list[_Named]) -> tuple[list[int], int | None] | None:
    """(the three joints, the tip joint or None) from anatomical slot words, or None when they do not name all three."""
    slots: dict[int, int] = {}
    for table in ((_THUMB_SLOTS, _FINGER_SLOTS) if finger == "thumb" else (_FINGER_SLOTS,)):
        slots = {}
        for j in joints:  # FE/AA twins share a slot: the first (nearest the wrist) is the keypoint
            k = table.get(j.slot_word) if j.slot_word is not None else None
            if k is not None:
                slots.setdefault(k, j.index)
        if all(k in slots for k in range(3)):  # a thumb named like a finger (MCP, PIP, DIP) gets the second table
            return [slots[0], slots[1], slots[2]], slots.get(3)
    return None


def _finger_keypoints(sk: _Skeleton, finger: str, joints: list[_Named]) -> list[int] | None:
    """The finger's 4 keypoints (3 joints + tip) from its joints in chain order, or None when they do not fit."""
    for a, b in zip(joints, joints[1:]):
        if not sk.is_below(b.index, a.index):
            return None
    chain_tip = _by_slot_words(finger, joints)
    if chain_tip is not None:
        chain, tip = chain_tip
    else:
        rest = [j for j in joints if finger == "thumb" or not any(w in j.rest for w in _META_WORDS)]
        tip_j = rest[-1] if rest and any(w in rest[-1].rest for w in _TIP_WORDS) else None
        if tip_j is None and len(rest) >= 4 and not sk.children[rest[-1].index]:
            tip_j = rest[-1]  # a leaf joint below three others is the tip (Mixamo's Index4)
        body = [j for j in rest if j is not tip_j]
        if len(body) < 3:
            return None
        chain = [j.index for j in body[-3:]]  # a fourth joint nearer the wrist is a metacarpal or carpal
        tip = tip_j.index if tip_j is not None else None
    if tip is None or not sk.is_below(tip, chain[-1]):
        kids = sk.children[chain[-1]]
        ends = [c for c in kids if sk.names[c] is None]
        if ends:
            tip = ends[0]
        elif len(kids) == 1:
            tip = kids[0]
        else:
            return None
    return [*chain, tip]


def _wrist(sk: _Skeleton, firsts: list[int], side: str | None) -> int | None:
    """The lowest common ancestor of the fingers' first joints, or a wrist-named joint above it."""
    def ancestors(i: int) -> list[int]:
        out = []
        while sk.parents[i] >= 0:
            i = sk.parents[i]
            out.append(i)
        return out

    common = set(ancestors(firsts[0]))
    for f in firsts[1:]:
        common &= set(ancestors(f))
    if not common:
        return None
    lca = max(common, key=lambda i: _depth(sk, i))
    for a in [lca, *ancestors(lca)]:
        c = _classify(sk, a)
        if c.finger is None and "wrist" in _tokens(sk.names[a] or "") and c.side in (side, None):
            return a
    return lca


def match_anatomical(sk: _Skeleton, where: str) -> dict[str, HandMap]:
    """Map hands named by finger words (thumb, index, middle/mid, ring, pinky/little) in any case and separator style,
    with anatomical slot words (CMC/MCP/IP, MCP/PIP/DIP, proximal/intermediate/distal, tip; FE/AA twins share a slot)
    or numbered chains (a metacarpal or carpal joint before the three is skipped), the side from a ``R``/``Right``/
    ``L``/``Left`` token (none: a one-hand skeleton) and the wrist from the chain structure.

    Returns:
        side -> :class:`HandMap` (convention ``"anatomical"``); empty when no hand fits.
    """
    groups: dict[tuple[str | None, str], list[_Named]] = {}
    for i, n in enumerate(sk.names):
        if n is None:
            continue
        c = _classify(sk, i)
        if c.finger is not None:
            groups.setdefault((c.side, c.finger), []).append(c)
    out: dict[str, HandMap] = {}
    for side in ("right", "left", None):
        kp_by_finger = []
        for finger in FINGERS:
            joints = sorted(groups.get((side, finger), []), key=lambda j: _depth(sk, j.index))
            got = _finger_keypoints(sk, finger, joints) if joints else None
            if got is None:
                break
            kp_by_finger.append(got)
        else:
            wrist = _wrist(sk, [k[0] for k in kp_by_finger], side)
            if wrist is None or any(not sk.is_below(k[0], wrist) for k in kp_by_finger):
                continue
            kp = (wrist, *(i for k in kp_by_finger for i in k))
            name = side or "right"
            if name in out:
                continue
            out[name] = HandMap(ANATOMICAL, name, kp, tuple(sk.label(i) for i in kp), side_known=side is not None)
    return out


# --------------------------------------------------------------------------------------------------- skeleton maps
@dataclass(frozen=True)
class SkeletonMap:
    """A user's map of BVH joints onto MANO keypoints, per side (``--skeleton-map FILE.json``).

    Attributes:
        source: the JSON file, for messages.
        sides: side ("right"/"left", or "" when the file names none) -> {keypoint index: joint name}.
    """

    source: str
    sides: dict[str, dict[int, str]]

    def apply(self, sk: _Skeleton, where: str) -> dict[str, HandMap]:
        """The HandMaps of the sides the map names, checked against the skeleton."""
        out: dict[str, HandMap] = {}
        for side, table in self.sides.items():
            kp: list[int] = []
            for k in range(NUM_KEYPOINTS):
                if k not in table:  # only a tip may be left out: its finger's End Site
                    last = kp[-1]
                    ends = [c for c in sk.children[last] if sk.names[c] is None]
                    if not ends:
                        raise BVHError(f"{where}: skeleton map {self.source}: {MANO_NAMES[k]} is not mapped and "
                                       f"{sk.label(last)!r} has no End Site to stand for it")
                    kp.append(ends[0])
                    continue
                i = sk.index.get(normalise_name(table[k]))
                if i is None:
                    raise BVHError(f"{where}: skeleton map {self.source}: joint {table[k]!r} ({MANO_NAMES[k]}) is "
                                   "not in the file")
                kp.append(i)
            for k in range(1, NUM_KEYPOINTS):
                above = kp[0] if (k - 1) % 4 == 0 else kp[k - 1]
                if not sk.is_below(kp[k], above):
                    raise BVHError(f"{where}: skeleton map {self.source}: {MANO_NAMES[k]} ({sk.label(kp[k])!r}) is "
                                   f"not below {sk.label(above)!r} in the hierarchy")
            name = side or "right"
            out[name] = HandMap("skeleton_map", name, tuple(kp), tuple(sk.label(i) for i in kp),
                                side_known=bool(side))
        return out


def _keypoint_index(value: object, where: str) -> int:
    if isinstance(value, bool):
        raise BVHError(f"{where}: expected a MANO keypoint name or index 0-20, got {value!r}")
    if isinstance(value, int):
        if 0 <= value < NUM_KEYPOINTS:
            return value
        raise BVHError(f"{where}: keypoint index {value} is outside 0-20")
    if isinstance(value, str) and value.strip().lower() in MANO_NAMES:
        return MANO_NAMES.index(value.strip().lower())
    raise BVHError(f"{where}: unknown keypoint {value!r}; expected an index 0-20 or one of {', '.join(MANO_NAMES)}")


def parse_skeleton_map(doc: object, source: str = "<skeleton map>") -> SkeletonMap:
    """Check a skeleton map document: ``{joint: keypoint}`` or ``{"right": {...}, "left": {...}}``.

    A keypoint is a MANO name (``"index_mcp"``) or index (0-20). Every keypoint except the five tips must be
    mapped, each once; an unmapped tip is its finger's End Site.

    Raises:
        BVHError: ``"<source>: <problem>"``.
    """
    if not isinstance(doc, Mapping) or not doc:
        raise BVHError(f"{source}: expected a JSON object of BVH joint name -> MANO keypoint (name or index)")
    nested = set(doc) <= {"right", "left"} and all(isinstance(v, Mapping) for v in doc.values())
    raw_sides = {k: v for k, v in doc.items()} if nested else {"": doc}
    sides: dict[str, dict[int, str]] = {}
    tips = {4, 8, 12, 16, 20}
    for side, table in raw_sides.items():
        label = f"{source}" + (f" ({side})" if side else "")
        by_kp: dict[int, str] = {}
        for joint, value in table.items():
            k = _keypoint_index(value, f"{label}: joint {joint!r}")
            if k in by_kp:
                raise BVHError(f"{label}: {MANO_NAMES[k]} is mapped twice ({by_kp[k]!r} and {joint!r})")
            by_kp[k] = str(joint)
        missing = [MANO_NAMES[k] for k in range(NUM_KEYPOINTS) if k not in by_kp and k not in tips]
        if missing:
            raise BVHError(f"{label}: keypoints not mapped: {', '.join(missing)} (only tips may be left out)")
        sides[side] = by_kp
    return SkeletonMap(source, sides)


def load_skeleton_map(path: str | Path) -> SkeletonMap:
    """Read a ``--skeleton-map`` JSON file (:func:`parse_skeleton_map`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise BVHError(f"{path}: cannot read the skeleton map ({exc.strerror or exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BVHError(f"{path}: skeleton map is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return parse_skeleton_map(doc, str(path))
