"""Checks a scenario's YAML against the dataclass schema before Drake's ``yaml_load_typed``
reads it, so every mistake ends in one message that names the file, the key and the value
and says what is allowed (Drake's own messages name neither the allowed keys nor the
field of a bad value).

Checked: unknown keys (the allowed ones listed), duplicate keys, the type of every value
(numbers, integers, booleans, strings, lists, null where a field is optional, the
``!SimulatedTail`` / ``!HardwareTail`` tags of a union), and that every number is finite.

Before any of that, ``check_yaml_bounds`` refuses, in one line, a document too big to be
a scenario or a rig file: more than ``MAX_YAML_BYTES``, nested deeper than
``MAX_YAML_DEPTH``, or more than ``MAX_YAML_NODES`` values once aliases are expanded (an
alias "bomb"). It reads the parser's event stream, which PyYAML produces without
recursion, so a 100,000-deep list is refused instead of ending in a RecursionError;
``read_yaml_file`` checks a file's size before reading it.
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


# Bounds on a scenario or rig YAML document (choice): the shipped files are about 4 KB,
# 4 levels deep and a few hundred values; these leave room for any hand-written file.
MAX_YAML_BYTES = 1 << 20  # 1 MiB
MAX_YAML_DEPTH = 32  # nested mappings and lists
MAX_YAML_NODES = 100_000  # scalars, mappings and lists, each alias counted as the values it repeats


# libyaml's event parser when PyYAML has it (25× faster: 0.36 s against 8.2 s for 100,000
# values here); both produce events without recursion.
_EVENT_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def check_yaml_bounds(text, where, max_bytes=MAX_YAML_BYTES, max_depth=MAX_YAML_DEPTH, max_nodes=MAX_YAML_NODES):
    """Raises ValueError (one line, naming ``where``) if the YAML ``text`` is longer than
    ``max_bytes`` (UTF-8), nests deeper than ``max_depth`` or holds more than ``max_nodes``
    values with aliases expanded; malformed YAML is left to the parser's own message."""
    size = len(text) if len(text) > max_bytes else len(text.encode("utf-8", "surrogatepass"))
    if size > max_bytes:
        raise ValueError(f"{where}: {size} bytes is too large for a YAML input; allowed: at most {max_bytes} bytes")
    counts = [0]  # values in each open collection, the document at the bottom
    anchors = {}
    open_anchors = []
    try:
        for event in yaml.parse(text, Loader=_EVENT_LOADER):
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                counts.append(1)
                open_anchors.append(event.anchor)
                if len(counts) - 1 > max_depth:
                    raise ValueError(f"{where}: nested more than {max_depth} levels deep (line "
                                     f"{event.start_mark.line + 1}); allowed: at most {max_depth} levels of "
                                     f"mappings and lists")
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                total, anchor = counts.pop(), open_anchors.pop()
                if anchor is not None:
                    anchors[anchor] = total
                counts[-1] += total
            elif isinstance(event, yaml.ScalarEvent):
                counts[-1] += 1
                if event.anchor is not None:
                    anchors[event.anchor] = 1
            elif isinstance(event, yaml.AliasEvent):
                counts[-1] += anchors.get(event.anchor, 1)
            if sum(counts) > max_nodes:
                raise ValueError(f"{where}: more than {max_nodes} values (aliases expanded); allowed: at most "
                                 f"{max_nodes}")
    except yaml.YAMLError as error:
        if "nesting depth" in str(error):  # libyaml's own bound (1000 levels): its scanner reads ahead
            mark = getattr(error, "problem_mark", None)
            line = f" (line {mark.line + 1})" if mark is not None else ""
            raise ValueError(f"{where}: nested more than {max_depth} levels deep{line}; allowed: at most "
                             f"{max_depth} levels of mappings and lists") from None
        return  # the parser that follows names the problem and where it is


def read_yaml_file(path, where, max_bytes=MAX_YAML_BYTES):
    """The text of a YAML file, its size checked before it is read (ValueError naming
    ``where``); OSError and UnicodeDecodeError propagate for the caller to word."""
    import os

    size = os.stat(path).st_size
    if size > max_bytes:
        raise ValueError(f"{where}: {size} bytes is too large for a YAML input; allowed: at most {max_bytes} bytes")
    with open(path, encoding="utf-8") as f:
        text = f.read(max_bytes + 1)  # a file that grew meanwhile is still read only this far
    check_yaml_bounds(text, where, max_bytes)
    return text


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
    """The YAML document in ``text`` (tags kept), or ValueError naming ``where``
    (``check_yaml_bounds`` first)."""
    check_yaml_bounds(text, where)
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
