"""Typer options generated from config dataclasses: a field's docstring is its ``--help``, its default is declared once.

A command names the dataclasses it is configured by::

    @app.command()
    @config_command(config=ConfigOptions(PPOConfig, aliases={"learning_rate": "--lr"}))
    def train(config: PPOConfig) -> None: ...

Each field of ``PPOConfig`` becomes an option (``learning_rate`` -> ``--learning-rate``, with ``--lr`` kept as an
alias), typed by the field's annotation, defaulting to the field's default, helped by the attribute docstring under the
field. The command receives one ``PPOConfig``, built from the options and checked by its ``validate()``; a refused
value ends the command with ``error: --option value: <why>`` and exit status 2 before anything runs.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

SCALAR_TYPES = (int, float, bool, str, Path)
"""Field types an option can carry as they are (plus ``X | None`` of the non-bool ones and ``tuple[X, ...]``)."""


def fail(message: str) -> NoReturn:
    """End the command: ``error: message`` on stderr, exit status 2 (what users get wrong)."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each dataclass field's attribute docstring (the string literal under the field), whitespace joined to one line."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):  # defined where no source is kept (an interactive session): no help text
            continue
        body = ast.parse(textwrap.dedent(source)).body[0].body
        for statement, after in zip(body, body[1:], strict=False):
            if (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                docs[statement.target.id] = " ".join(after.value.value.split())
    return docs


def option_type(hint: Any, name: str) -> Any:
    """The annotation typer parses a field of type ``hint`` with; TypeError for a type an option cannot carry."""
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if hint in SCALAR_TYPES:
        return hint
    if origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
        inner = next(a for a in args if a is not type(None))
        if inner in SCALAR_TYPES and inner is not bool:
            return hint
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis and args[0] in SCALAR_TYPES:
        return list[args[0]]
    raise TypeError(f"field {name!r} of type {hint!r} cannot be a command-line option: exclude it or nest it")


def _validation_error(cls: type, values: Mapping[str, Any]) -> str | None:
    """Why ``cls(**values)`` is refused by its ``validate()``, or None when it is accepted."""
    try:
        instance = cls(**values)
        if hasattr(instance, "validate"):
            instance.validate()
    except ValueError as error:
        return str(error)
    return None


@dataclasses.dataclass(frozen=True)
class ConfigOptions:
    """How one command offers one config dataclass on its command line."""

    cls: type
    """The config dataclass; its ``validate()``, where it has one, checks every instance built."""
    include: tuple[str, ...] | None = None
    """The fields offered, in the dataclass's order (default: every field not excluded, nested or an argument)."""
    exclude: tuple[str, ...] = ()
    """Fields left at the dataclass's default (internal ones, or ones this command does not use)."""
    prefix: str = ""
    """Prefix of the option names, e.g. "kickstart-" for --kickstart-temperature."""
    aliases: Mapping[str, str | tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """Older option names that keep working, by field, e.g. {"learning_rate": "--lr"}."""
    defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """This command's default where it differs from the dataclass's, by field (its --help says so)."""
    bounds: Mapping[str, tuple[float | None, float | None]] = dataclasses.field(default_factory=dict)
    """(minimum, maximum), either None, by field: range checks the dataclass's validate() leaves to its callers."""
    arguments: tuple[str, ...] = ()
    """Fields given as positional arguments instead of options."""
    nested: Mapping[str, ConfigOptions] = dataclasses.field(default_factory=dict)
    """Fields that are dataclasses (or override dicts) themselves, offered through their own options."""
    partial: bool = False
    """Build a dict of the offered fields (overrides, as DefenseSpec.ppo) instead of an instance."""
    panel: bool = True
    """List the options in a --help panel of their own, titled with the dataclass's name."""

    def offered(self) -> list[dataclasses.Field]:
        """The fields with an option or argument of their own, in the dataclass's order."""
        fields = dataclasses.fields(self.cls)
        unknown = set(self.include or ()) | set(self.exclude) | set(self.aliases) | set(self.defaults) | set(
            self.bounds) | set(self.arguments) | set(self.nested)
        unknown -= {f.name for f in fields}
        if unknown:
            raise TypeError(f"{self.cls.__name__} has no field(s) {sorted(unknown)}")
        return [f for f in fields if f.name not in self.exclude and f.name not in self.nested
                and (self.include is None or f.name in self.include or f.name in self.arguments)]

    def names(self, name: str) -> list[str]:
        """The option names of field ``name``: the generated one first, then its aliases."""
        aliases = self.aliases.get(name, ())
        return [f"--{self.prefix}{name.replace('_', '-')}", *((aliases,) if isinstance(aliases, str) else aliases)]

    def default(self, field: dataclasses.Field) -> Any:
        """This command's default of ``field`` (``inspect.Parameter.empty`` when it is required)."""
        if field.name in self.defaults:
            return self.defaults[field.name]
        if field.default is not dataclasses.MISSING:
            return field.default
        if field.default_factory is not dataclasses.MISSING:
            return field.default_factory()
        return inspect.Parameter.empty

    def parameters(self, group: str) -> list[inspect.Parameter]:
        """The typer parameters of this config, named ``<group>__<field>`` (nested: ``<group>__<field>__<sub>``)."""
        hints = typing.get_type_hints(self.cls)
        docs = field_docs(self.cls)
        offered = {f.name for f in self.offered()}
        result: list[inspect.Parameter] = []
        for field in dataclasses.fields(self.cls):
            if field.name in self.nested:
                result += self.nested[field.name].parameters(f"{group}__{field.name}")
            elif field.name in offered:
                kind = option_type(hints[field.name], f"{self.cls.__name__}.{field.name}")
                default = self.default(field)
                result.append(inspect.Parameter(
                    f"{group}__{field.name}", inspect.Parameter.KEYWORD_ONLY, annotation=Annotated[
                        kind, self._typer_info(field, kind, docs.get(field.name, ""))],
                    default=list(default) if isinstance(default, tuple) else default))
        return result

    def _typer_info(self, field: dataclasses.Field, kind: Any, doc: str) -> Any:
        if field.name in self.arguments:
            return typer.Argument(help=doc, metavar=field.name, show_default=False)
        if field.name in self.defaults:
            base = field.default if field.default is not dataclasses.MISSING else field.default_factory()
            doc += f" (this command's default; {self.cls.__name__}'s is {base!r})"
        names = self.names(field.name)
        if kind is bool:
            names = [f"{n}/--no-{n[2:]}" for n in names]
        low, high = self.bounds.get(field.name, (None, None))
        return typer.Option(*names, help=doc, min=low, max=high,
                            rich_help_panel=self.cls.__name__ if self.panel else None)

    def build(self, group: str, given: dict[str, Any]) -> Any:
        """The instance (or, when partial, the dict) of this config from the command's values; refuses bad ones."""
        nested = {name: sub.build(f"{group}__{name}", given) for name, sub in self.nested.items()}
        values = {f.name: given.pop(f"{group}__{f.name}") for f in self.offered()}
        values = {name: tuple(v) if isinstance(v, list) else v for name, v in values.items()}
        error = _validation_error(self.cls, {**values, **nested})
        if error is not None:
            fail(self._blamed(values, nested, error))
        return values if self.partial else self.cls(**values, **nested)

    def _blamed(self, values: dict[str, Any], nested: dict[str, Any], error: str) -> str:
        """``error`` prefixed with the options to blame: each given value that alone makes the defaults refused, or
        else every value that differs from its default; no prefix when the defaults themselves are refused."""
        fields = {f.name: f for f in self.offered()}
        base = {name: value if self.default(fields[name]) is inspect.Parameter.empty else self.default(fields[name])
                for name, value in values.items()}
        if _validation_error(self.cls, {**base, **nested}) is not None:
            return error
        changed = [name for name in values if values[name] != base[name]]
        blamed = [name for name in changed if _validation_error(self.cls, {**base, **nested, name: values[name]})]
        return ", ".join(self._shown(name, values[name]) for name in blamed or changed) + f": {error}"

    def _shown(self, name: str, value: Any) -> str:
        option = self.names(name)[0]
        if isinstance(value, bool):
            return option if value else f"--no-{option[2:]}"
        return f"{option} {value}"


def _resolved(parameter: inspect.Parameter, namespace: dict[str, Any]) -> inspect.Parameter:
    annotation = parameter.annotation
    if isinstance(annotation, str):
        annotation = eval(annotation, namespace)
    return parameter.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=annotation)


def config_command(**groups: ConfigOptions) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Replace each parameter of a command named in ``groups`` by its config's options; the command receives the
    built config there. Put it under ``@app.command()``."""

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(command)
        if set(groups) - set(signature.parameters):
            raise TypeError(f"{command.__name__} has no parameter(s) {sorted(set(groups) - set(signature.parameters))}")
        parameters: list[inspect.Parameter] = []
        for parameter in signature.parameters.values():
            if parameter.name in groups:
                parameters += groups[parameter.name].parameters(parameter.name)
            else:
                parameters.append(_resolved(parameter, command.__globals__))

        def run(**given: Any) -> Any:
            built = {name: group.build(name, given) for name, group in groups.items()}
            return command(**given, **built)

        for attribute in ("__module__", "__name__", "__qualname__", "__doc__"):
            setattr(run, attribute, getattr(command, attribute))
        run.__signature__ = inspect.Signature(parameters)  # type: ignore[attr-defined]
        return run

    return decorate
