"""The package imports one way: no import cycle, and the tools' library never imports a command."""

import ast
from pathlib import Path

import flower_seg_ros
from flower_seg_ros.cli import SUBCOMMANDS

PACKAGE = Path(flower_seg_ros.__file__).parent


def _import_graph():
    """Return ``{module: modules of the package it imports}``, at any depth of the code."""
    modules = {}
    for path in PACKAGE.rglob('*.py'):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix('').parts)
        modules['.'.join(parts[:-1] if parts[-1] == '__init__' else parts)] = path
    graph = {}
    for name, path in modules.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    full = f'{node.module}.{alias.name}'
                    if full in modules:
                        edges.add(full)
                    elif node.module in modules:
                        edges.add(node.module)
            elif isinstance(node, ast.Import):
                edges.update(alias.name for alias in node.names if alias.name in modules)
        graph[name] = edges - {name}
    return graph


def _cycle(graph):
    """Return one import cycle of ``graph`` as a list of modules, or None."""
    state = {}

    def visit(node, path):
        state[node] = 'open'
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 'open':
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = 'done'
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start, [start])
            if found:
                return found
    return None


def test_the_package_has_no_import_cycle():
    graph = _import_graph()
    assert 'flower_seg_ros.tools.lib.ray_pool' in graph
    assert _cycle(graph) is None


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': set()}) == ['a', 'b', 'c', 'a']


def test_the_tools_library_and_the_core_never_import_a_command_module():
    graph = _import_graph()
    commands = {f'flower_seg_ros.tools.{module}' for module in SUBCOMMANDS.values()}
    assert commands <= set(graph)
    for name, imported in graph.items():
        if name.startswith(('flower_seg_ros.tools.lib', 'flower_seg_ros.core')):
            assert not imported & commands, name
