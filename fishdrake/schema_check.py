"""Checks a scenario's YAML against the dataclass schema before Drake's ``yaml_load_typed``
reads it, so every mistake ends in one message that names the file, the key and the value
and says what is allowed (Drake's own messages name neither the allowed keys nor the
field of a bad value).

Checked: unknown keys (the allowed ones listed), duplicate keys, the type of every value
(numbers, integers, booleans, strings, lists, null where a field is optional, the
``!SimulatedTail`` / ``!HardwareTail`` tags of a union), and that every number is finite.
"""

import dataclasses
import math
import re
import typing

import yaml


# YAML 1.2 (Drake's reader) takes 2e1 and 1e-7 as numbers; PyYAML follows YAML 1.1,
# whose floats need a dot, and hands them over as strings.
_YAML12_FLOAT = re.compile(r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)[eE][-+]?[0-9]+$")


def yaml12_number(value):
    """``value`` as YAML 1.2 reads it: a string such as "2e1" or "1e-7" (a number
    there, a string to PyYAML) becomes the float; anything else is returned as it is."""
    if isinstance(value, str) and _YAML12_FLOAT.match(value.strip()):
        return float(value)
    return value


class _Tagged(dict):
    """A mapping that carried a YAML tag (a union's choice)."""

    def __init__(self, tag, mapping):
        super().__init__(mapping)
        self.tag = tag


class _Loader(yaml.SafeLoader):
    pass


def _mapping(loader, node, deep=True):
    seen = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise ValueError(f"line {key_node.start_mark.line + 1}: key {key!r} appears twice "
                             f"(first on line {seen[key] + 1}); give each key once")
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


def _tagged(loader, tag_suffix, node):
    mapping = _mapping(loader, node) if isinstance(node, yaml.MappingNode) else {}
    return _Tagged(tag_suffix, mapping)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
_Loader.add_multi_constructor("!", _tagged)


def read_yaml(text, where):
    """The YAML document in ``text`` (tags kept), or ValueError naming ``where``."""
    try:
        return yaml.load(text, Loader=_Loader)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ValueError(f"{where}: not valid YAML{at}: {getattr(error, 'problem', None) or error}") from None


def _type_name(kind):
    if kind is float:
        return "a number"
    if kind is int:
        return "an integer"
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    origin = typing.get_origin(kind)
    if origin in (list, typing.List):
        return f"a list of {_type_name(typing.get_args(kind)[0]).replace('a ', '', 1)}s"
    return getattr(kind, "__name__", str(kind))


def check(value, schema, where, path=""):
    """Raises ValueError naming ``where`` and the key path for the first value of ``value``
    (a parsed YAML mapping) that ``schema`` (a dataclass type) does not allow."""
    if not isinstance(value, dict):
        raise ValueError(f"{where}: {path or 'the scenario'} must be a mapping of fields, got {value!r}")
    hints = typing.get_type_hints(schema)
    names = [f.name for f in dataclasses.fields(schema)]
    for key, item in value.items():
        full = f"{path}.{key}" if path else str(key)
        if key not in names:
            raise ValueError(f"{where}: {full}: unknown field; allowed in "
                             f"{path or 'a scenario'}: {', '.join(names)}")
        _check_value(item, hints[key], where, full)


def _check_value(item, kind, where, path):
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin is typing.Union:
        options = [a for a in args if a is not type(None)]
        if item is None:
            if type(None) in args:
                return
            raise ValueError(f"{where}: {path} = null is not allowed; give {_type_name(options[0])}")
        if len(options) > 1 and all(dataclasses.is_dataclass(a) for a in options):
            tags = {a.__name__: a for a in options}
            tag = getattr(item, "tag", None)
            if tag not in tags:
                raise ValueError(f"{where}: {path} needs one of the tags {', '.join('!' + t for t in tags)} "
                                 f"before its fields, got {('!' + tag) if tag else 'no tag'}")
            check(dict(item), tags[tag], where, path)
            return
        _check_value(item, options[0], where, path)
        return
    if dataclasses.is_dataclass(kind):
        check(item, kind, where, path)
        return
    if origin in (list, typing.List):
        if not isinstance(item, list):
            raise ValueError(f"{where}: {path} = {item!r} must be {_type_name(kind)} in brackets, e.g. [0.1, 0.08]")
        for i, element in enumerate(item):
            _check_value(element, args[0], where, f"{path}[{i}]")
        return
    if kind is bool:
        if not isinstance(item, bool):
            raise ValueError(f"{where}: {path} = {item!r} must be true or false")
        return
    if kind is int:
        if isinstance(item, bool) or not isinstance(item, int):
            raise ValueError(f"{where}: {path} = {item!r} must be an integer")
        return
    if kind is float:
        item = yaml12_number(item)
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise ValueError(f"{where}: {path} = {item!r} must be a number")
        if not math.isfinite(item):
            raise ValueError(f"{where}: {path} = {item!r} must be a finite number")
        return
    if kind is str and not isinstance(item, str):
        raise ValueError(f"{where}: {path} = {item!r} must be a string")
