#!/usr/bin/env python3
"""Checks the docker/ files without a Docker engine: every path a Dockerfile COPYs from the
build context exists (and is not excluded by .dockerignore), every `--from` stage is defined
earlier, every script it copies is executable, and every compose service builds from files that
exist or uses an image another service builds. Exits non-zero listing each problem.
Usage: scripts/check_docker.py  (needs PyYAML)"""
import fnmatch
import os
import shlex
import sys

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def instructions(path):
    """(keyword, args) per instruction, continuation lines joined, comments dropped."""
    out, cur = [], ""
    for line in open(path):
        s = line.rstrip("\n")
        if not cur and s.lstrip().startswith("#"):
            continue
        if s.endswith("\\"):
            cur += s[:-1] + " "
            continue
        cur += s
        if cur.strip():
            kw, _, rest = cur.strip().partition(" ")
            out.append((kw.upper(), rest.strip()))
        cur = ""
    return out


def ignored(rel, patterns):
    return any(fnmatch.fnmatch(rel, p) or rel.startswith(p.rstrip("/") + "/") for p in patterns)


def check_dockerfile(path, context, problems):
    patterns = []
    ignore_file = os.path.join(context, ".dockerignore")
    if os.path.exists(ignore_file):
        patterns = [l.strip() for l in open(ignore_file) if l.strip() and not l.startswith("#")]
    stages = set()
    name = os.path.relpath(path, REPO)
    for kw, rest in instructions(path):
        if kw == "FROM":
            parts = rest.split()
            if len(parts) >= 3 and parts[-2].upper() == "AS":
                stages.add(parts[-1])
        elif kw in ("COPY", "ADD"):
            args = shlex.split(rest)
            flags = [a for a in args if a.startswith("--")]
            paths = [a for a in args if not a.startswith("--")]
            src_stage = next((f.split("=", 1)[1] for f in flags if f.startswith("--from=")), None)
            if src_stage is not None:
                if src_stage not in stages:
                    problems.append(f"{name}: COPY --from={src_stage}: no such earlier stage")
                continue
            for src in paths[:-1]:
                full = os.path.join(context, src)
                if not os.path.exists(full):
                    problems.append(f"{name}: COPY {src}: missing from the build context")
                elif ignored(src.rstrip("/"), patterns):
                    problems.append(f"{name}: COPY {src}: excluded by .dockerignore")
                elif src.endswith(".sh") and not os.access(full, os.X_OK):
                    problems.append(f"{name}: COPY {src}: not executable")
    if not stages and "FROM" not in {k for k, _ in instructions(path)}:
        problems.append(f"{name}: no FROM")


def main():
    problems = []
    compose_path = os.path.join(REPO, "docker", "compose.yaml")
    compose = yaml.safe_load(open(compose_path))
    built_images = set()
    dockerfiles = set()
    for svc, spec in compose["services"].items():
        build = spec.get("build")
        if build:
            context = os.path.normpath(os.path.join(REPO, "docker", build.get("context", ".")))
            df = os.path.join(context, build.get("dockerfile", "Dockerfile"))
            if not os.path.exists(df):
                problems.append(f"compose service {svc}: {df} does not exist")
            else:
                dockerfiles.add((df, context))
            if "image" in spec:
                built_images.add(spec["image"])
    for svc, spec in compose["services"].items():
        if "build" not in spec and spec.get("image") not in built_images:
            problems.append(f"compose service {svc}: image {spec.get('image')} is built by no service")
        for dep in spec.get("depends_on", []):
            if dep not in compose["services"]:
                problems.append(f"compose service {svc}: depends on unknown service {dep}")
    for df, context in sorted(dockerfiles):
        check_dockerfile(df, context, problems)
    for p in problems:
        print("check_docker:", p, file=sys.stderr)
    print(f"check_docker: {len(dockerfiles)} Dockerfiles, {len(compose['services'])} services, {len(problems)} problems")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
