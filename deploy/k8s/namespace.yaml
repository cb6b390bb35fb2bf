---
# The namespace the manifests use (kustomization.yaml sets it on every object).
apiVersion: v1
kind: Namespace
metadata:
  name: driftlab
  labels:
    app.kubernetes.io/name: driftlab
    # The pod runs as non-root with no capabilities: the restricted Pod Security Standard holds.
    pod-security.kubernetes.io/enforce: restricted
