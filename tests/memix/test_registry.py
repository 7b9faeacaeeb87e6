"""Registries: lazy targets, unknown names, duplicates, per-plugin isolation."""

from __future__ import annotations

import sys
import types

import pytest

import memix
from memix.errors import (
    ComponentImportError,
    DuplicateComponentError,
    PluginLoadError,
    UnknownComponentError,
)
from memix.plugins import MemixPluginWarning, create_plugin_manager
from memix.registry import Registries, Registry, get_registries


def test_lazy_target_is_imported_on_first_get_and_cached(monkeypatch):
    module = types.ModuleType("fake_lazy_components")
    module.Thing = type("Thing", (), {})
    reg = Registry("score")
    reg.register("thing", "fake_lazy_components:Thing", plugin="p")
    assert reg.entry("thing").lazy
    monkeypatch.setitem(sys.modules, "fake_lazy_components", module)
    assert reg.get("thing") is module.Thing
    monkeypatch.delitem(sys.modules, "fake_lazy_components")
    assert reg.get("thing") is module.Thing  # cached, not re-imported
    assert reg.origin("thing") == "p"
    assert reg.names() == ["thing"] and "thing" in reg and len(reg) == 1


def test_unknown_name_lists_valid_names_and_suggests():
    reg = Registry("selector")
    for name in ("bottom_k", "top_k", "all"):
        reg.register(name, f"m:{name}", plugin="builtins")
    with pytest.raises(UnknownComponentError) as info:
        reg.get("botom_k")
    err = info.value
    assert (err.kind, err.name) == ("selector", "botom_k")
    assert err.valid == ["all", "bottom_k", "top_k"]
    assert err.suggestions[0] == "bottom_k"
    assert str(err) == (
        "unknown selector 'botom_k'. Did you mean 'bottom_k'? Valid selectors: all, bottom_k, "
        "top_k. Run `memix plugins` to see what each installed plugin provides."
    )
    with pytest.raises(UnknownComponentError, match=r"unknown selector 'zzz'\. Valid"):
        reg.get("zzz")


def test_duplicate_name_names_both_plugins():
    reg = Registry("gate")
    reg.register("ttt3r", "a:B", plugin="builtins")
    with pytest.raises(DuplicateComponentError) as info:
        reg.register("ttt3r", "c:D", plugin="memix-fancy")
    assert (info.value.first_plugin, info.value.second_plugin) == ("builtins", "memix-fancy")
    assert "'builtins' and 'memix-fancy'" in str(info.value)
    assert reg.entry("ttt3r").target == "a:B"  # the first registration is untouched


def test_bad_targets():
    reg = Registry("writer")
    with pytest.raises(ValueError, match=r"must look like 'package\.module:Attr'"):
        reg.register("x", "no_colon_here", plugin="p")
    with pytest.raises(ValueError, match="non-empty"):
        reg.register(" ", "a:b", plugin="p")
    reg.register("missing_mod", "memix_no_such_module_xyz:A", plugin="p")
    with pytest.raises(ComponentImportError, match="cannot import module 'memix_no_such"):
        reg.get("missing_mod")
    reg.register("missing_attr", "memix.registry:NoSuchThing", plugin="p")
    with pytest.raises(ComponentImportError, match="has no attribute 'NoSuchThing'"):
        reg.get("missing_attr")


class _PluginA:
    @memix.hookimpl
    def register_selectors(self, register):
        register("shared_name", "a_mod:A")
        register("only_a", "a_mod:OnlyA")


class _PluginB:
    @memix.hookimpl
    def register_selectors(self, register):
        register("shared_name", "b_mod:B")


class _Raising:
    @memix.hookimpl
    def register_gates(self, register):
        register("before_error", "r_mod:X")
        raise RuntimeError("boom in plugin")


def _pm(*plugins, strict=False):
    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=strict, disabled=[])
    for name, plugin in plugins:
        assert pm.add_plugin(plugin, name)
    return pm


def test_conflict_between_plugins_is_reported_and_neither_wins():
    pm = _pm(("plug-a", _PluginA()), ("plug-b", _PluginB()))
    with pytest.warns(MemixPluginWarning, match="'plug-a' and 'plug-b'"):
        regs = Registries.from_plugin_manager(pm)
    with pytest.raises(DuplicateComponentError, match="'plug-a' and 'plug-b'"):
        regs.selectors.get("shared_name")
    assert "shared_name" not in regs.selectors.names()
    assert regs.selectors.origin("only_a") == "plug-a"
    assert regs.selectors.origin("bottom_k") == "builtins"
    (error,) = regs.errors
    assert (error.plugin, error.hook) == ("plug-b", "register_selectors")
    assert [f.stage for f in pm.failures] == ["hook register_selectors"]


def test_conflict_with_a_builtin_is_fatal_in_strict_mode():
    class Shadow:
        @memix.hookimpl
        def register_scores(self, register):
            register("dot", "x:Y")

    pm = _pm(("shadow", Shadow()), strict=True)
    with pytest.raises(PluginLoadError, match="'builtins' and 'shadow'"):
        Registries.from_plugin_manager(pm)


def test_exception_inside_a_hook_keeps_other_plugins():
    pm = _pm(("raising", _Raising()))
    with pytest.warns(MemixPluginWarning, match="raising.*hook register_gates.*boom"):
        regs = Registries.from_plugin_manager(pm)
    assert regs.gates.names() == ["before_error", "none", "ttsa3r", "ttt3r"]
    assert pm.failures[0].error == "RuntimeError: boom in plugin"


def test_isolated_registries_do_not_see_each_other():
    pm = _pm(("plug-a", _PluginA()))
    assert "only_a" in Registries.from_plugin_manager(pm).selectors
    clean = Registries.from_plugin_manager(_pm())
    assert "only_a" not in clean.selectors
    assert clean.kind("selector") is clean.selectors and clean.kind("gates") is clean.gates
    with pytest.raises(UnknownComponentError, match="Did you mean 'gate'"):
        clean.kind("gatee")


def test_builtin_names_and_targets_match_core_spec():
    regs = Registries.from_plugin_manager(_pm())
    assert regs.scores.names() == ["attn", "cos", "dot"]
    assert regs.partitions.names() == ["contiguous", "grid"]
    assert regs.selectors.names() == ["all", "bottom_k", "none", "random_k", "top_k"]
    assert regs.gates.names() == ["none", "ttsa3r", "ttt3r"]
    assert regs.writers.names() == ["per_layer", "single"]
    assert regs.backbones.names() == ["toy"]
    assert regs.selectors.entry("bottom_k").target == "memix.builtins.selectors:BottomKSelector"
    assert regs.components_of("builtins")["writers"] == ["per_layer", "single"]


@pytest.mark.parametrize(
    ("attr", "name"),
    [
        ("scores", "dot"),
        ("scores", "cos"),
        ("scores", "attn"),
        ("partitions", "contiguous"),
        ("partitions", "grid"),
        ("selectors", "bottom_k"),
        ("selectors", "top_k"),
        ("selectors", "random_k"),
        ("selectors", "all"),
        ("selectors", "none"),
        ("gates", "none"),
        ("gates", "ttt3r"),
        ("gates", "ttsa3r"),
        ("writers", "single"),
        ("writers", "per_layer"),
        ("backbones", "toy"),
    ],
)
def test_every_builtin_target_resolves(attr, name):
    regs = Registries.from_plugin_manager(_pm())
    component = getattr(regs, attr).get(name)
    assert isinstance(component, type)
    if attr != "backbones":
        assert hasattr(component, "Params")


def test_process_wide_registries_are_shared():
    assert get_registries() is get_registries()
    assert memix.get_registries is get_registries
