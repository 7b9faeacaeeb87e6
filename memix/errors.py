"""Exception types shared by the memix core.

Every error a user can cause through configuration (a policy file, a component name, a
plugin) derives from :class:`MemixError`. Its ``str()`` is the complete user-facing message:
what was expected, what was found and where, and what is valid. The ``memix`` CLI prints
these messages without a traceback and exits with status 2.
"""

from __future__ import annotations

from collections.abc import Iterable


class MemixError(Exception):
    """Base class of every user-facing memix error; ``str(err)`` is the message to show."""


class UnknownComponentError(MemixError, LookupError):
    """A component name that no registry entry has.

    Attributes:
        kind: the component kind, singular (``"score"``, ``"selector"``, ...).
        name: the name that was asked for.
        valid: the registered names of that kind, sorted.
        suggestions: close matches of ``name`` among ``valid`` (``difflib``), best first.
    """

    def __init__(self, kind: str, name: str, valid: Iterable[str], suggestions: Iterable[str]):
        self.kind = kind
        self.name = name
        self.valid = sorted(valid)
        self.suggestions = list(suggestions)
        super().__init__(unknown_name_message(kind, name, self.valid, self.suggestions))

    def __reduce__(self):  # keep picklable with the custom __init__ signature
        return (type(self), (self.kind, self.name, self.valid, self.suggestions))


class DuplicateComponentError(MemixError, ValueError):
    """Two plugins registered the same component name for one kind."""

    def __init__(self, kind: str, name: str, first_plugin: str, second_plugin: str):
        self.kind = kind
        self.name = name
        self.first_plugin = first_plugin
        self.second_plugin = second_plugin
        super().__init__(
            f"{kind} {name!r} is registered by two plugins: {first_plugin!r} and "
            f"{second_plugin!r}. Uninstall or disable one of them "
            f"(MEMIX_DISABLE_PLUGINS={second_plugin}); meanwhile each plugin's {kind} is "
            f"reachable under its namespaced name, e.g. '{second_plugin}:{name}'"
        )

    def __reduce__(self):
        return (type(self), (self.kind, self.name, self.first_plugin, self.second_plugin))


class ReservedComponentError(DuplicateComponentError):
    """A plugin registered a name one of memix's own plugins already has: the core's wins."""

    def __init__(self, kind: str, name: str, first_plugin: str, second_plugin: str):
        super().__init__(kind, name, first_plugin, second_plugin)
        MemixError.__init__(
            self,
            f"{kind} {name!r} is registered by two plugins: {first_plugin!r} and "
            f"{second_plugin!r}. {name!r} is memix's own and stays memix's; the {kind} of "
            f"plugin {second_plugin!r} is reachable as '{second_plugin}:{name}' (give it "
            "another name in that plugin)",
        )


class ComponentImportError(MemixError, ImportError):
    """A registered ``"module:attr"`` target could not be imported."""


class PluginLoadError(MemixError, RuntimeError):
    """A plugin failed to load (raised only in strict mode, ``MEMIX_STRICT_PLUGINS=1``)."""


class PolicyError(MemixError, ValueError):
    """A policy that cannot be loaded or validated.

    ``str(err)`` is the full user-facing text (source, line, field path, what is valid).

    Attributes:
        source: where the policy came from: a file path, ``"preset 'name'"``,
            ``"<string>"`` or ``"<override>"``.
        issues: one :class:`PolicyIssue` per problem found.
    """

    def __init__(self, message: str, *, source: str = "<policy>", issues=()):
        self.source = source
        self.issues = list(issues)
        super().__init__(message)


class ContractError(MemixError, TypeError):
    """A component or adapter that does not implement its kind's protocol
    (:mod:`memix.protocols`): the message names the member, the component and the plugin
    that registered it."""


class InputError(MemixError, ValueError):
    """A bad input given to a command or an entry point: an option value, a stream, an output
    folder, a weights file, a resume that does not match. The message names the option, file or
    frame and what would be valid."""


class FrameSizeError(InputError):
    """A frame a backbone cannot take as it is: smaller than one of its patches, or so
    elongated that its preprocessing leaves less than a patch (see
    :func:`memix.frame_checks.check_frame_size`)."""


class InputFileNotFoundError(MemixError, FileNotFoundError):
    """An input file that does not exist (or is a folder where a file is needed)."""


class ExecutorError(MemixError, RuntimeError):
    """An executor for jobs could not be started or reached (a local Ray instance that did not
    come up, a Ray cluster address that does not answer). The message names what was being
    started, the underlying reason in one line, and what to do instead."""


def unknown_name_message(kind: str, name: str, valid: list[str], suggestions: list[str]) -> str:
    """The shared wording for an unknown component name."""
    hint = f" Did you mean {suggestions[0]!r}?" if suggestions else ""
    listing = ", ".join(valid) if valid else "(none registered)"
    return (
        f"unknown {kind} {name!r}.{hint} Valid {kind}s: {listing}. "
        "Run `memix plugins` to see what each installed plugin provides."
    )
