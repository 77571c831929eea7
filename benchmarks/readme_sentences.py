"""Sentence lengths of a Markdown file (default: README.md): the median and the longest, in words.

Code blocks, tables, headings and images are left out; each list item and each paragraph is split
into sentences at a full stop, question or exclamation mark followed by a space (or the end).
Inline code and link text count as words; link targets do not.

    python benchmarks/readme_sentences.py [FILE] [--longest N]
"""

from __future__ import annotations

import argparse
import re
import statistics
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SENTENCE_END = re.compile(r"(?<=[.!?])\s+")
LINK = re.compile(r"!?\[([^\]]*)\]\([^)]*\)")
ABBREVIATIONS = ("e.g.", "i.e.", "etc.", "vs.", "Fig.", "No.")
"""Full stops that do not end a sentence."""


def prose_blocks(markdown: str) -> list[str]:
    """Paragraphs and list items, each on one line, without code blocks, tables, headings or images."""
    blocks: list[list[str]] = [[]]
    in_code = False
    for line in markdown.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            in_code = not in_code
            blocks.append([])
            continue
        if in_code or stripped.startswith(("|", "#", "![")) or not stripped:
            blocks.append([])
            continue
        if re.match(r"([-*+]|\d+\.)\s", stripped):  # a list item starts a block of its own
            blocks.append([])
            stripped = re.sub(r"^([-*+]|\d+\.)\s+", "", stripped)
        blocks[-1].append(stripped)
    return [" ".join(block) for block in blocks if block]


def sentences(markdown: str) -> list[str]:
    found = []
    for block in prose_blocks(markdown):
        text = LINK.sub(r"\1", block)
        for abbreviation in ABBREVIATIONS:
            text = text.replace(abbreviation, abbreviation.replace(".", "\0"))
        found += [s.replace("\0", ".") for s in SENTENCE_END.split(text) if s.strip()]
    return found


def words(sentence: str) -> int:
    return len(sentence.split())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("file", nargs="?", type=Path, default=REPO / "README.md")
    parser.add_argument("--longest", type=int, default=0, help="also print the N longest sentences")
    args = parser.parse_args()
    found = sentences(args.file.read_text())
    lengths = [words(s) for s in found]
    print(
        f"{args.file.name}: {len(found)} sentences, median {statistics.median(lengths):g} words, "
        f"longest {max(lengths)}"
    )
    for sentence in sorted(found, key=words, reverse=True)[: args.longest]:
        print(f"{words(sentence):4d}  {sentence}")


if __name__ == "__main__":
    main()
