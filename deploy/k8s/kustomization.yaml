# `kubectl apply -k deploy/k8s`: dynav's services in the namespace dynav (deploy/README.md,
# "Kubernetes"). To run an image from a registry instead of a locally loaded dynav:0.1.0:
#   (cd deploy/k8s && kustomize edit set image dynav=REGISTRY/dynav:0.1.0)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: dynav
resources:
  - namespace.yaml
  - zenohd.yaml
  - policy-server.yaml
  - learner.yaml
  - rollout-workers.yaml
