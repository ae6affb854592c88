"""The project's error types. Command-line tools turn :class:`VQACEError` into one line and exit code 2."""


class VQACEError(Exception):
    """Base class of every error vqace raises on purpose (bad input, incompatible artefacts)."""


class InputError(VQACEError):
    """A user-supplied file or argument is wrong. The message names the file and the problem."""


class BVHError(InputError):
    """A BVH file could not be parsed or makes no sense as a hand recording."""


class CompatibilityError(VQACEError):
    """Two artefacts (dataset, tokenizer, env, hand model) disagree on joints, ranges or fps."""


class MissingDependencyError(VQACEError):
    """An optional dependency (e.g. lerobot) is not installed."""


class ShapeError(InputError, ValueError):
    """An array or tensor argument has the wrong shape, dtype or value range. The message names the argument."""


def reject_unknown_fields(cls, data, where: str, noun: str = "field", known_noun: str = "known") -> None:
    """Raise :class:`InputError` naming the first key of ``data`` that is not a field of the dataclass ``cls``.

    The one check behind every config's ``from_dict`` (a typo in a JSON / YAML file fails at once, naming it).
    """
    import dataclasses

    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(f"{where}: unknown {noun} {unknown[0]!r} ({known_noun}: {sorted(known)})")
