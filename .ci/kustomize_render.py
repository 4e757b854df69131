#!/usr/bin/env python3
"""Render a kustomization offline (kubectl is not in Debian bookworm), for CI validation.

    python3 .ci/kustomize_render.py docker/k8s > rendered.yaml

Implements only the kustomize fields that docker/k8s uses, with kustomize's semantics, and
fails on any other field so that nothing is silently dropped:
  resources   local YAML files (multi-document allowed), in order
  namespace   sets metadata.namespace on every object
  labels      list of {pairs, includeSelectors, includeTemplates}; includeSelectors must be
              false (selectors are left alone); includeTemplates adds the pairs to pod templates
  images      {name, newName, newTag, digest} applied to containers and initContainers
Needs PyYAML.
"""
import os
import sys

import yaml

SUPPORTED = {"apiVersion", "kind", "resources", "namespace", "labels", "images"}


def fail(msg):
    sys.exit(f"kustomize_render: {msg}")


def split_image(ref):
    """'repo/name:tag' -> ('repo/name', ':tag'); digests and registry ports are kept apart."""
    if "@" in ref:
        name, digest = ref.split("@", 1)
        return name, "@" + digest
    slash = ref.rfind("/")
    colon = ref.rfind(":")
    if colon > slash:
        return ref[:colon], ref[colon:]
    return ref, ""


def pod_specs(obj):
    spec = obj.get("spec") or {}
    if obj.get("kind") == "Pod":
        yield spec
    tmpl = spec.get("template")
    if isinstance(tmpl, dict):
        yield tmpl.setdefault("spec", {})
    job = spec.get("jobTemplate")  # CronJob
    if isinstance(job, dict):
        yield job.get("spec", {}).get("template", {}).setdefault("spec", {})


def render(root):
    path = os.path.join(root, "kustomization.yaml")
    with open(path) as f:
        k = yaml.safe_load(f)
    unknown = set(k) - SUPPORTED
    if unknown:
        fail(f"{path}: unsupported fields {sorted(unknown)}")
    if k.get("kind") != "Kustomization":
        fail(f"{path}: kind must be Kustomization")
    objs = []
    for res in k.get("resources", []):
        p = os.path.join(root, res)
        if not os.path.isfile(p):
            fail(f"{path}: resource {res!r} is not a file (directories and URLs unsupported)")
        with open(p) as f:
            docs = [d for d in yaml.safe_load_all(f) if d is not None]
        if not docs:
            fail(f"{p}: no object")
        objs.extend(docs)
    ns = k.get("namespace")
    for o in objs:
        md = o.setdefault("metadata", {})
        if ns:
            md["namespace"] = ns
        for entry in k.get("labels", []):
            extra = set(entry) - {"pairs", "includeSelectors", "includeTemplates"}
            if extra:
                fail(f"{path}: labels entry has unsupported fields {sorted(extra)}")
            if entry.get("includeSelectors", False):
                fail(f"{path}: labels.includeSelectors: true is unsupported")
            pairs = entry.get("pairs") or {}
            md.setdefault("labels", {}).update(pairs)
            if entry.get("includeTemplates", False):
                tmpl = (o.get("spec") or {}).get("template")
                if isinstance(tmpl, dict):
                    tmpl.setdefault("metadata", {}).setdefault("labels", {}).update(pairs)
        for spec in pod_specs(o):
            for c in spec.get("containers", []) + spec.get("initContainers", []):
                name, suffix = split_image(c.get("image", ""))
                for img in k.get("images", []):
                    if img.get("name") != name:
                        continue
                    new = img.get("newName", name)
                    if "digest" in img:
                        suffix = "@" + img["digest"]
                    elif "newTag" in img:
                        suffix = ":" + str(img["newTag"])
                    c["image"] = new + suffix
    return objs


def main():
    if len(sys.argv) != 2:
        fail("usage: kustomize_render.py DIR")
    objs = render(sys.argv[1])
    yaml.safe_dump_all(objs, sys.stdout, sort_keys=False, default_flow_style=False)


if __name__ == "__main__":
    main()
