---
# kubectl apply -k deploy/k8s (after creating the two Secrets: docs/deploy.md, "Kubernetes").
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: driftlab
resources:
  - namespace.yaml
  - service.yaml
  - statefulset.yaml
images:
  - name: registry.example.org/driftlab
    newTag: 0.1.0
