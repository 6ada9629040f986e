"""Configuration: shipped TOML scenarios, the user's file, ``--set KEY=VALUE`` overrides.

The key set and each key's type are those of ``scenarios/defaults.toml``; the effective
configuration is defaults ← scenario file ← ``--config`` file ← ``--set`` (in order).
Every mistake raises ``UserInputError`` with one line naming the key and what is allowed.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import difflib
import math
import re
import tomllib
from dataclasses import fields
from importlib import resources
from pathlib import Path

from multirate_arm.systems.errors import UserInputError
from .schema import TABLE1_KEYS, ScenarioConfig, table1_key_error

#: the default parent folder of a command's own output (simulate, analyze, schedule, sweep, montecarlo);
#: ``reproduce`` writes its report to results/ (README), so a run never lands in an experiment's folder
RUNS = "runs"


def default_folder(name: str, suffix: str = "", prefix: str = "") -> Path:
    """A command's output folder when --out is not given: runs/<prefix><name><suffix>, ``name``
    the run's name (``scenario.name``: a shipped scenario's name or a scenario file's stem unless
    the file sets it) or, for a study, the scenario argument's stem."""
    return Path(RUNS) / f"{prefix}{name}{suffix}"

_SCENARIO_PACKAGE = "multirate_arm.diagrams"


def _read_packaged(name: str) -> dict:
    text = resources.files(_SCENARIO_PACKAGE).joinpath(f"scenarios/{name}.toml").read_text()
    return tomllib.loads(text)


def defaults() -> dict:
    """The default raw table, from the schema (``schema.py``; defaults.toml is generated from it)."""
    from .schema import defaults_dict

    return defaults_dict()


def scenario_names() -> list[str]:
    folder = resources.files(_SCENARIO_PACKAGE).joinpath("scenarios")
    return sorted(p.name[:-5] for p in folder.iterdir()
                  if p.name.endswith(".toml") and p.name != "defaults.toml")


def read_toml_file(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")   # a byte order mark (some editors write one) is no TOML
    except FileNotFoundError:
        raise UserInputError(f"config file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise UserInputError(f"cannot read config file {str(path)!r}: {getattr(err, 'strerror', None) or err}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise UserInputError(f"config file {str(path)!r} is not valid TOML: {err}") from None


def _is_file_name(scenario: str) -> bool:
    """Whether the scenario argument names a TOML file (any case: MINE.TOML too), not a shipped scenario."""
    return scenario.lower().endswith(".toml")


def scenario_config(name_or_path: str) -> dict:
    """The raw table of a shipped scenario (by name) or of a scenario TOML file (by path)."""
    if _is_file_name(name_or_path):
        if not Path(name_or_path).exists():
            raise UserInputError(f"scenario file {name_or_path!r} does not exist (shipped scenarios: "
                                 f"{', '.join(scenario_names())})")
        table = read_toml_file(name_or_path)
        kind = table.get("scenario", {}).get("kind") if isinstance(table.get("scenario"), dict) else None
        if not kind:
            raise UserInputError(f"scenario file {name_or_path!r} has no scenario.kind; set it under [scenario] to "
                                 "\"tracking\" (a controlled run) or \"open_loop\" (start from a copy of a shipped "
                                 "scenario: 'multirate-arm config mr_ff_observer > my_scenario.toml')")
        return table
    names = scenario_names()
    if name_or_path not in names:
        if Path(name_or_path).suffix or "/" in name_or_path:
            raise UserInputError(f"scenario file {name_or_path!r}: a scenario file must end in .toml; "
                                 f"shipped scenarios: {', '.join(names)}")
        import difflib

        close = difflib.get_close_matches(name_or_path, names, n=1, cutoff=0.6)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise UserInputError(f"unknown scenario {name_or_path!r}; {hint}known: {', '.join(names)}")
    return _read_packaged(name_or_path)


def _kind(value) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__


def _merge(base: dict, override: dict, path: str = "", schema: dict | None = None) -> None:
    """Merge ``override`` into ``base`` in place, checking keys and types against ``base``.

    The ``model`` table also takes every ``plant`` key (a model parameter differing from the
    simulated plant's): those are checked against the plant's types.
    """
    for key, value in override.items():
        where = f"{path}{key}"
        if path == "model." and key not in base and key in schema["plant"]:
            base[key] = copy.deepcopy(schema["plant"][key])
        if path == "model." and key not in base:
            from .schema import MODEL_ONLY_KEYS

            if key in MODEL_ONLY_KEYS:
                base[key] = copy.deepcopy(MODEL_ONLY_KEYS[key])
        if key not in base:
            if path:
                from .schema import MODEL_ONLY_KEYS

                extra = set(schema["plant"]) | set(MODEL_ONLY_KEYS) if path == "model." else set()
                valid = ", ".join(sorted(set(base) | extra))
                raise UserInputError(f"unknown key {where!r}{_did_you_mean(key, set(base) | extra)}; "
                                     f"valid keys of [{path[:-1]}]: {valid}")
            owners = [t for t, keys in (schema or base).items() if isinstance(keys, dict) and key in keys]
            if owners and not isinstance(value, dict):   # a key written above every [table] header
                tables = " or ".join(f"[{t}]" for t in owners)
                raise UserInputError(f"{key!r} is a key of {tables}, not a table: write it under that table's "
                                     f"header (or --set {owners[0]}.{key}=...)")
            raise UserInputError(f"unknown table {key!r}{_did_you_mean(key, set(base))}; "
                                 f"valid tables: {', '.join(sorted(base))}")
        expected, got = _kind(base[key]), _kind(value)
        per_joint = _per_joint(path, key) or (path == "model." and _per_joint("plant.", key))
        if expected == "list" and got == "number" and per_joint:
            base[key] = value  # a scalar for a per-joint key: the schema broadcasts it to every joint
            continue
        if expected == "number" and got == "list" and per_joint:
            base[key] = copy.deepcopy(value)   # a vector where an earlier layer (or the plant key a
            continue                           # model key follows) gave a scalar; the schema checks it
        if key == "locked_positions" and path in ("plant.", "model.") and got == "table":
            value = [[name, v] for name, v in value.items()]   # {joint = value} as [[joint, value], ...]
            got = "list"
        if path == "timing." and key == "schedule" and got in ("string", "list"):
            base[key] = value   # "auto" or a list of rows, whichever an earlier layer gave (checked by the schema)
            continue
        if expected == "table":
            if got != "table":
                raise UserInputError(f"{where} must be a table of keys, not a {got}")
            _merge(base[key], value, where + ".", schema if schema is not None else base)
            continue
        if got != expected:
            shown = _toml_value(value) if isinstance(value, bool) else repr(value)   # TOML's true, not True
            # a per-joint vector also takes one number for every joint
            wanted = "number or a list of numbers" if expected == "list" and per_joint else expected
            raise UserInputError(f"{where} = {shown}: must be a {wanted} (like {_toml_value(base[key])})"
                                 + WRONG_TYPE_HINTS.get(where, ""))
        if expected == "number" and isinstance(base[key], int) and not isinstance(base[key], bool) \
                and isinstance(value, float):
            if not value.is_integer():
                raise UserInputError(f"{where} = {value!r}: must be a whole number")
            value = int(value)
        if expected == "list" and base[key] and _kind(base[key][0]) == "number":
            if not all(_kind(v) == "number" for v in value):
                raise UserInputError(f"{where} = {value!r}: must be a list of numbers")
        base[key] = copy.deepcopy(value)


def _per_joint(path: str, key: str) -> bool:
    """Whether ``path + key`` is a per-joint vector (a scalar is then broadcast to every joint)."""
    from .schema import SECTIONS

    table = path[:-1]
    cls = SECTIONS.get(table)
    if cls is None:
        return False
    meta = next((f.metadata for f in fields(cls) if f.name == key), None)
    return bool(meta) and meta["rule"].endswith("joint_vector")


#: what a value of the wrong type for these keys most likely meant
WRONG_TYPE_HINTS = {
    "feedback.weights": "; your own weights go in feedback.Q (5 per joint) and feedback.R (1 per joint)",
    "observer.gain": "; your own observer poles go in observer.poles, with observer.gain = \"poles\"",
}


def _shown(text) -> str:
    """An argument as an error line shows it: as given, or quoted with escapes where it holds a
    line break or another unprintable character (the error stays one line)."""
    text = str(text)
    return text if text.isprintable() else repr(text)


class Once(argparse.Action):
    """The argparse action of --config and --out in every command that takes them: an option given
    once (a second one silently replaced the first: a second --config dropped the first file's
    keys, a second --out wrote somewhere else than the first said), and not empty (--out "" wrote
    into the default folder). A default does not count."""

    def __call__(self, parser, namespace, values, option_string=None):
        given = getattr(namespace, "_given_once", set())
        if self.dest in given:
            hint = "give one file (put what both set into it)" if self.dest == "config" else "give it once"
            parser.error(f"{option_string} given twice ({_shown(getattr(namespace, self.dest))} and {_shown(values)}); "
                         f"{hint}")
        if not str(values).strip():   # an unset $OUT: the default folder's run was replaced
            parser.error(f"{option_string} {values!r}: an empty path; give a "
                         f"{'folder' if self.metavar == 'DIR' else 'file name'}")
        setattr(namespace, "_given_once", given | {self.dest})
        setattr(namespace, self.dest, values)


class SetOnce(argparse.Action):
    """The argparse action of --set: each KEY=VALUE appended, a KEY given twice refused (the last
    one silently won, where the Python API's overrides refuse it)."""

    def __call__(self, parser, namespace, values, option_string=None):
        sets = list(getattr(namespace, self.dest) or [])
        key = values.partition("=")[0].strip()
        earlier = next((s for s in sets if s.partition("=")[0].strip() == key), None)
        if earlier is not None and "=" in values:
            parser.error(f"{option_string} {_shown(key)} given twice ({_shown(earlier)} and {_shown(values)}); give it once")
        setattr(namespace, self.dest, sets + [values])


def add_config_arguments(p) -> None:
    """The arguments every command that loads a configuration takes: SCENARIO, --config, --set."""
    p.add_argument("scenario", help="a shipped scenario name (see 'scenarios') or a scenario .toml file")
    p.add_argument("--config", metavar="FILE", action=Once, help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action=SetOnce, default=[], dest="sets",
                   help="override one key, the value in TOML syntax (repeatable, each key once)")


def _did_you_mean(name: str, names) -> str:
    """ " (did you mean 'Ts'?)" for the closest valid name, case aside; "" when none is close."""
    folded = {n.lower(): n for n in names}
    if name.lower() in folded:
        return f" (did you mean {folded[name.lower()]!r}?)"
    close = difflib.get_close_matches(name.lower(), list(folded), n=1, cutoff=0.6)
    return f" (did you mean {folded[close[0]]!r}?)" if close else ""


def parse_set(assignment: str) -> dict:
    """``KEY=VALUE`` (dotted key, value in TOML syntax) as a nested table."""
    if "=" not in assignment:
        raise UserInputError(f"--set {assignment!r}: expected KEY=VALUE, e.g. plant.friction=false")
    key, _, value = assignment.partition("=")
    key = key.strip()
    parts = key.split(".")
    if len(parts) < 2 or not all(p.strip() and p.replace("_", "").isalnum() for p in parts):
        raise UserInputError(f"--set {assignment!r}: KEY must be TABLE.NAME, e.g. timing.Ts")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        # A bare word is taken as a string: --set feedback.kind=lqr, --set plant.urdf=arms/my.urdf
        bare = value.strip()
        if bare and bare[0] not in "[{\"'" and not any(c.isspace() or c in ",=#\"'[]{}" for c in bare):
            parsed = bare
        else:
            raise UserInputError(f"--set {assignment!r}: {value.strip()!r} is not a TOML value "
                                 "(numbers, true/false, \"strings\", [lists])") from None
    table: dict = {}
    node = table
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = parsed
    return table


def _relative_urdf(table: dict, folder: str | Path | None) -> dict:
    """A relative plant.urdf / model.urdf made absolute, relative to ``folder``: a TOML file's
    own folder, the current directory for ``--set`` (so that a run's config.toml, which holds the
    absolute path, reads from anywhere); ``folder`` None leaves it as it is (a shipped scenario)."""
    if folder is None:
        return table
    for section in ("plant", "model"):
        urdf = table.get(section, {}).get("urdf") if isinstance(table.get(section), dict) else None
        if isinstance(urdf, str) and urdf and not Path(urdf).is_absolute():
            table[section]["urdf"] = str((Path(folder) / urdf).resolve())
    return table


@contextlib.contextmanager
def _named_after(source: str | None):
    """A ``UserInputError`` raised inside begins with the file ``source`` (None: as it is)."""
    try:
        yield
    except UserInputError as err:
        if source is None:
            raise
        raise UserInputError(f"{source}: {err}") from None


def merged_table(scenario: str, config_file: str | None = None, sets: list[str] = (),
                 explicit: set | None = None, origin: dict | None = None) -> dict:
    """The raw nested table defaults ← scenario ← ``config_file`` ← each ``--set``, with keys and
    TOML types checked (values are checked by ``schema.parse``). ``explicit``: a set that receives
    the "table.key" names the user gave (``config_file`` and ``--set``; a scenario file is not the
    user's per-joint choice). ``origin``: a dict that receives "table.key" → the file that set it
    last (a scenario or --config file; a shipped scenario or a --set: None)."""
    config = defaults()
    layers = [_relative_urdf(scenario_config(scenario), Path(scenario).parent if _is_file_name(scenario) else None)]
    # where a key or type error is (a file's name; a shipped scenario's and a --set's speak for themselves)
    sources = [scenario if _is_file_name(scenario) else None]
    if config_file:
        layers.append(_relative_urdf(read_toml_file(config_file), Path(config_file).parent))
        sources.append(config_file)
    layers += [_relative_urdf(parse_set(s), Path.cwd()) for s in sets]
    sources += [None] * len(sets)
    for layer, source in zip(layers, sources):
        with _named_after(source):
            _merge(config, layer, schema=config)
        if origin is not None:
            origin.update({f"{table}.{key}": source for table, keys in layer.items() if isinstance(keys, dict)
                           for key in keys})
    if explicit is not None:
        for layer in layers[1:]:
            explicit.update(f"{table}.{key}" for table, keys in layer.items() if isinstance(keys, dict)
                            for key in keys)
    if not config["scenario"]["name"]:
        config["scenario"]["name"] = Path(scenario).stem
    return config


def load_config(scenario: str, config_file: str | None = None, sets: list[str] = ()):
    """The effective configuration of a run as the typed ``schema.ScenarioConfig``, every key and
    value checked once (defaults ← scenario ← ``config_file`` ← each ``--set``)."""
    from .schema import parse

    explicit: set = set()
    origin: dict = {}
    table = merged_table(scenario, config_file, sets, explicit, origin)
    try:
        return parse(table, frozenset(explicit))   # per-joint scalars broadcast
    except UserInputError as err:
        with _named_after(_file_of_the_key(str(err), origin)):
            raise


def _file_of_the_key(message: str, origin: dict) -> str | None:
    """The file that set the key an error message begins with ("timing.Ts = -1.0: …",
    "timing.schedule[1] …"; ``merged_table``'s ``origin``), or None."""
    key = re.match(r"([a-z_]+\.[A-Za-z_0-9]+)\b", message)
    return origin.get(key.group(1)) if key else None


def name_the_file(message: str, scenario: str, config_file: str | None, sets=()) -> str:
    """An error raised after the configuration was read (a design's, a schedule's) with the name
    of the file that set its key in front, as ``load_config``'s own errors have it; as it is when
    no file set it or the message names one already."""
    files = [f for f in (scenario if _is_file_name(scenario) else None, config_file) if f]
    if not files or any(message.startswith(f"{f}: ") for f in files):
        return message
    origin: dict = {}
    try:
        merged_table(scenario, config_file, sets, origin=origin)
    except (UserInputError, OSError):
        return message
    source = _file_of_the_key(message, origin)
    return message if source is None else f"{source}: {message}"


# --- writing ---------------------------------------------------------------------------------
def require_tracking(config: ScenarioConfig, what: str) -> None:
    """A one-line error unless ``config`` is a tracking scenario: ``what`` says what the command
    does that needs one (``"analyze covers a feedback loop around the observer"``)."""
    if config.scenario.kind != "tracking":
        raise UserInputError(f"scenario {config.scenario.name!r} has scenario.kind = {config.scenario.kind!r}: "
                             f"{what} (a \"tracking\" scenario, e.g. mr_ff_observer)")


def _toml_value(value) -> str:
    """One value in TOML syntax (``schema.toml_value``)."""
    from .schema import toml_value

    return toml_value(value)


def dumps_toml(config: ScenarioConfig, annotate: bool = False) -> str:
    """TOML text of a two-level configuration; ``annotate``: each key's doc and unit as a comment."""
    from .schema import annotated_toml, toml_value

    if hasattr(config, "to_dict"):
        config = config.to_dict()
    if annotate:
        return annotated_toml(config, "The effective configuration (multirate-arm config); units in brackets.")
    lines = []
    for table, keys in config.items():
        lines.append(f"[{table}]")
        for key, value in keys.items():
            lines.append(f"{key} = {toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def printed_table(config: ScenarioConfig) -> dict:
    """The raw table that ``multirate-arm config`` prints: with a rigid ``plant.urdf`` without the
    Table 1 link keys (``TABLE1_KEYS``), which that arm takes from its URDF and refuses when set;
    loading the printed text gives the same configuration."""
    table = config.to_dict()
    urdf = config.plant.urdf
    if urdf:
        from multirate_arm.systems.plant.urdf_arm import is_flexible_form

        if not is_flexible_form(urdf):   # a Table 1 key the user set is refused, as simulate refuses it
            _refuse_table1_keys(config, "plant")
            _refuse_table1_keys(config, "model")
            table["plant"] = {k: v for k, v in table["plant"].items() if k not in TABLE1_KEYS}
    return table


# --- typed views of the configuration ----------------------------------------------------------

def _refuse_table1_keys(config: ScenarioConfig, table: str) -> None:
    """With plant.urdf the links come from the URDF: a Table 1 key set is a mistake, not ignored."""
    from .schema import PlantSection

    defaults = {f.name: f.default for f in fields(PlantSection)}
    for key in TABLE1_KEYS:
        if getattr(config.plant, key) != defaults[key] or (table == "model" and getattr(config.model, key) is not None):
            where = "model" if table == "model" and getattr(config.model, key) is not None else "plant"
            raise table1_key_error(f"{where}.{key}")


def flexible_arm(config: ScenarioConfig, table: str = "plant"):
    """The arm converted from ``plant.urdf`` (``urdf_arm.FlexibleArm``) of the simulated plant
    (``"plant"``) or of the controllers' model (``"model"``: [model] keys override the
    plant's), or None for the generated two-link arm or a URDF already in the flexible form."""
    if table == "model" and config.model.urdf is not None:
        try:
            return _flexible_arm(config, table)
        except UserInputError as err:   # the model's own URDF: its key named as the user gave it
            text = str(err)
            if text.startswith("plant.urdf"):
                raise UserInputError("model.urdf" + text[len("plant.urdf"):]) from None
            raise
    return _flexible_arm(config, table)


def _flexible_arm(config: ScenarioConfig, table: str):
    from multirate_arm.systems.plant.parameters import PER_JOINT_FIELDS
    from multirate_arm.systems.plant.urdf_arm import cached_flexible_arm, is_flexible_form

    value = config.model_value if table == "model" else (lambda key: getattr(config.plant, key))
    urdf = value("urdf")
    nj = config.num_joints
    scales = tuple(tuple(getattr(config.model, key) or (1.0,) * nj) for key in ("mass_scale", "inertia_scale")) \
        if table == "model" else ()
    scaled = any(v != 1.0 for v in sum(scales, ()))
    if not urdf or is_flexible_form(urdf):
        if scaled:
            raise UserInputError("model.mass_scale / model.inertia_scale need an arm from its rigid URDF "
                                 "(plant.urdf); for the two-link arm set model.Mr1, model.Mr2, model.R")
        return None
    limit = tuple(value("torque_limit"))

    def convert(source):
        return cached_flexible_arm(
            source, {k: tuple(value(k)) for k in PER_JOINT_FIELDS}, joints=tuple(value("joints")) or None,
            locked_positions=tuple(value("locked_positions")) or None, base_pose=tuple(value("base_pose")),
            torque_limit=None if all(math.isinf(v) for v in limit) else limit, friction=value("friction"),
            coulomb_velocity=float(value("coulomb_velocity")), gravity=value("gravity"),
            gravity_vector=tuple(value("gravity_vector")))

    _refuse_table1_keys(config, table)
    if table == "model" and config.model.urdf:   # its joint count first: the plant's per-joint keys would be blamed
        joints = cached_flexible_arm(urdf, {"Im": 1.0, "n": 1.0, "k": 1.0}, joints=tuple(value("joints")) or None,
                                     locked_positions=tuple(value("locked_positions")) or None,
                                     base_pose=tuple(value("base_pose"))).joints
        if len(joints) != nj:
            raise UserInputError(f"model.urdf's arm has {len(joints)} controlled joint{'s' if len(joints) != 1 else ''} ({', '.join(joints)}) "
                                 f"and the plant's has {nj}: the model must have the plant's joints (choose them "
                                 "with model.joints)")
    arm = convert(urdf)
    if scaled:   # the model's links scaled in the URDF, so that every model built from it agrees
        from multirate_arm.systems.plant.urdf_arm import scale_link_inertias

        arm = convert(scale_link_inertias(urdf, arm.links, *scales))
    return arm


def arm_parameters(config: ScenarioConfig, table: str = "plant"):
    """``ArmParameters`` of the simulated plant (``"plant"``) or of the controllers' model
    (``"model"``: each [model] key set overrides the plant's, key by key).

    With a rigid ``plant.urdf`` the parameters carry that URDF (``rigid_urdf``): every model
    built from them (M(q), C, G, the §3 model) is the URDF's, and its effort limits are the
    torque limits unless ``plant.torque_limit`` overrides them. Otherwise the Table 1 keys
    describe the generated two-link arm (an already-flexible URDF replaces its links)."""
    from multirate_arm.systems.plant.parameters import PER_JOINT_FIELDS, ArmParameters

    arm = flexible_arm(config, table)
    if arm is not None:
        return arm.params
    value = config.model_value if table == "model" else (lambda key: getattr(config.plant, key))
    nj = config.num_joints
    if nj != 2:
        raise UserInputError(f"{table}.Im has {nj} values; the Table 1 keys describe the two-link arm: for "
                             f"another arm name its URDF in plant.urdf (rigid, or with motor_i / spring_i joints)")
    vectors = {name: tuple(value(name)) for name in PER_JOINT_FIELDS + ("torque_limit",)}
    return ArmParameters.table1(**{k: float(value(k)) for k in TABLE1_KEYS}, l2=float(value("l1")),
                                friction=value("friction"), coulomb_velocity=float(value("coulomb_velocity")),
                                gravity=value("gravity"), gravity_vector=tuple(value("gravity_vector")),
                                **vectors)
