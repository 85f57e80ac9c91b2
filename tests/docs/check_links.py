#!/usr/bin/env python3
"""ctest docs.links: every relative link of the repository's Markdown files names a file or folder that exists.

  check_links.py REPO_ROOT
Reads every *.md under REPO_ROOT that git tracks (or, outside a git checkout, every *.md but build folders), takes
inline links and images `[text](target)` outside code blocks and code spans, drops web addresses and #anchors, and
resolves the rest against the file's folder. HTML comments are skipped. Prints each broken link; exit 1 if any."""
import os
import re
import subprocess
import sys

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto:, ...


def markdown_files(root):
    try:
        out = subprocess.run(["git", "-C", root, "ls-files", "-co", "--exclude-standard", "*.md"], check=True,
                             capture_output=True, text=True).stdout.split()
        return [os.path.join(root, f) for f in out if os.path.exists(os.path.join(root, f))]
    except (OSError, subprocess.CalledProcessError):
        found = []
        for folder, dirs, files in os.walk(root):
            dirs[:] = [d for d in dirs if not d.startswith((".", "build"))]
            found += [os.path.join(folder, f) for f in files if f.endswith(".md")]
        return found


def links(text):
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    text = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)  # fenced code blocks
    text = re.sub(r"`[^`\n]*`", "", text)  # code spans
    for m in LINK.finditer(text):
        yield m.group(1)


def main():
    root = os.path.abspath(sys.argv[1])
    files = markdown_files(root)
    broken, checked = [], 0
    for path in sorted(files):
        with open(path, encoding="utf-8") as f:
            text = f.read()
        for target in links(text):
            if EXTERNAL.match(target) or target.startswith("#"):
                continue
            checked += 1
            rel = target.split("#", 1)[0]
            resolved = os.path.normpath(os.path.join(os.path.dirname(path), rel))
            if not os.path.exists(resolved):
                broken.append(f"{os.path.relpath(path, root)}: ({target}) -> "
                              f"{os.path.relpath(resolved, root)}: no such file")
    print(f"docs.links: {checked} relative links in {len(files)} Markdown files")
    for b in broken:
        print("broken:", b)
    if not files or checked == 0:
        print("docs.links: FAILED: no Markdown file or no relative link found under", root)
        return 1
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
