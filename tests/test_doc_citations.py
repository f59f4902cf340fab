"""No comment or docstring in the tracked Python cites a Markdown file that is not in the repository.

Design notes kept outside the tree (a method note, a style guide) mean nothing to a reader of the code, so a
citation has to resolve: to a path from the repository root, to a path beside the citing file, or to the name of
a file the code itself writes (a report's ``table.md``). Names inside ordinary string literals are data, not
citations, and are not checked.
"""

from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MD_NAME = re.compile(r"(?<![\w./-])([\w./-]*\w\.md)\b")

def python_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
    this = Path(__file__).resolve()  # its own literals name missing files on purpose
    return [ROOT / p for p in out if (ROOT / p).is_file() and (ROOT / p).resolve() != this]


def docstrings(tree: ast.AST) -> list[ast.Constant]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                found.append(first.value)
    return found


def prose_and_literals(source: str) -> tuple[list[str], list[str]]:
    """(comments and docstrings, every other string literal) of one module."""
    tree = ast.parse(source)
    docs = docstrings(tree)
    doc_ids = {id(d) for d in docs}
    literals = [n.value for n in ast.walk(tree)
                if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in doc_ids]
    comments = [tok.string for tok in tokenize.generate_tokens(io.StringIO(source).readline)
                if tok.type == tokenize.COMMENT]
    return comments + [d.value for d in docs], literals


def citations() -> tuple[set[tuple[str, str]], set[str]]:
    cited: set[tuple[str, str]] = set()
    written: set[str] = set()
    for path in python_files():
        prose, literals = prose_and_literals(path.read_text(encoding="utf-8"))
        rel = path.relative_to(ROOT).as_posix()
        for text in prose:
            cited.update((rel, name) for name in MD_NAME.findall(text))
        for text in literals:
            written.update(Path(name).name for name in MD_NAME.findall(text))
    return cited, written


def unresolved() -> set[tuple[str, str]]:
    cited, written = citations()
    missing = set()
    for rel, name in cited:
        beside = (ROOT / rel).parent / name
        if (ROOT / name).exists() or beside.exists() or Path(name).name in written:
            continue
        missing.add((rel, name))
    return missing


def test_no_comment_cites_a_markdown_file_that_is_not_in_the_repository():
    new = unresolved()
    assert not new, "comments or docstrings citing files not in the repository (state the fact instead): " + \
        ", ".join(f"{rel}: {name}" for rel, name in sorted(new))


def test_the_check_sees_comments_and_docstrings_but_not_data(tmp_path: Path):
    source = '"""Module (NOTES.md 1.2)."""\nx = "out.md"  # see ELSEWHERE.md\ndef f():\n    """(docs/x.md)"""\n'
    prose, literals = prose_and_literals(source)
    assert {n for t in prose for n in MD_NAME.findall(t)} == {"NOTES.md", "ELSEWHERE.md", "docs/x.md"}
    assert [n for t in literals for n in MD_NAME.findall(t)] == ["out.md"]
