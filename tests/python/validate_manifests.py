"""Validates Kubernetes manifests against the API's own schemas, offline, with kubernetes-validate.

Usage: validate_manifests.py --kubernetes-version 1.37.0 [--strict] PATH...

Each PATH is a YAML file or a directory (its *.yaml and *.yml files, recursively). Every
document of every file is checked against the JSON schemas that kubernetes-validate ships for
that Kubernetes version (generated from the API's OpenAPI spec); --strict uses the strict
variant, which refuses fields the API does not define. Kustomize's own files
(kustomize.config.k8s.io) are not API objects: they are reported as skipped, with their kind.
A key given twice in one mapping makes the file unreadable (an error), as it does for the API
server.

Prints one JSON object on stdout:

    {"validator": "kubernetes-validate 1.37.0", "kubernetes_version": "1.37.0",
     "schema_version": "1.37", "strict": true, "versions": ["1.25.0", ...],
     "files": [{"path": "...", "error": null | "why the file could not be read",
                "documents": [{"index": 0, "kind": "Deployment", "api_version": "apps/v1",
                               "name": "zenohd", "status": "valid" | "invalid" | "skipped",
                               "error": null | "what is wrong", "path": "spec.replicas"}]}]}

Exits 0 when the report was written (whatever it says), 2 on bad usage.
"""

import argparse
import json
import os
import sys

import kubernetes_validate
import yaml
from kubernetes_validate import utils

KUSTOMIZE_GROUP = "kustomize.config.k8s.io/"


class UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, except that a key given twice in one mapping is an error (the
    API server's decoder refuses it; PyYAML would keep the last value silently)."""


def _unique_mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, "found duplicate key %r" % (key,), key_node.start_mark)
        seen.add(key)
    return yaml.constructor.SafeConstructor.construct_mapping(loader, node, deep)


UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def yaml_files(paths):
    out = []
    for p in paths:
        if os.path.isdir(p):
            for d, _, names in os.walk(p):
                out.extend(os.path.join(d, n) for n in names if n.endswith((".yaml", ".yml")))
        else:
            out.append(p)
    return sorted(out)


def check_document(doc, version, strict):
    kind = doc.get("kind") if isinstance(doc, dict) else None
    api_version = doc.get("apiVersion") if isinstance(doc, dict) else None
    meta = doc.get("metadata") if isinstance(doc, dict) else None
    name = meta.get("name") if isinstance(meta, dict) else None
    entry = {"kind": kind, "api_version": api_version, "name": name, "status": "valid", "error": None, "path": None}
    if not isinstance(doc, dict) or not isinstance(kind, str) or not isinstance(api_version, str):
        entry.update(status="invalid", error="not a Kubernetes object: it needs apiVersion and kind")
        return entry
    if api_version.startswith(KUSTOMIZE_GROUP):
        entry.update(status="skipped", error="a kustomize file, not an API object")
        return entry
    try:
        utils.validate(doc, version, strict)
    except utils.ValidationError as e:
        entry.update(status="invalid", error=e.message, path=".".join(str(p) for p in e.path) or None)
    except utils.SchemaNotFoundError as e:
        entry.update(status="invalid", error=e.message)
    except (utils.VersionNotSupportedError, utils.InvalidSchemaError) as e:
        entry.update(status="invalid", error=e.message)
    return entry


def check_file(path, version, strict):
    report = {"path": path, "error": None, "documents": []}
    try:
        with open(path, encoding="utf-8") as f:
            docs = list(yaml.load_all(f, Loader=UniqueKeyLoader))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        report["error"] = "%s: %s" % (type(e).__name__, e)
        return report
    for index, doc in enumerate(docs):
        if doc is None:  # an empty document (a trailing ---, or comments only)
            continue
        entry = check_document(doc, version, strict)
        entry["index"] = index
        report["documents"].append(entry)
    return report


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kubernetes-version", required=True, help="e.g. 1.37.0; must be one the package ships")
    ap.add_argument("--strict", action="store_true", help="refuse fields the API does not define")
    ap.add_argument("paths", nargs="+")
    args = ap.parse_args()
    versions = sorted(set(utils.all_versions()), key=utils.Version)
    if args.kubernetes_version not in versions:
        print("kubernetes-validate %s ships schemas for %s, not %s"
              % (kubernetes_validate.__version__, ", ".join(versions), args.kubernetes_version), file=sys.stderr)
        return 2
    report = {
        "validator": "kubernetes-validate %s" % kubernetes_validate.__version__,
        "kubernetes_version": args.kubernetes_version,
        "schema_version": utils.major_minor(args.kubernetes_version),
        "strict": args.strict,
        "versions": versions,
        "files": [check_file(p, args.kubernetes_version, args.strict) for p in yaml_files(args.paths)],
    }
    json.dump(report, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
