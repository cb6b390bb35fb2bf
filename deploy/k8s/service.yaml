---
# Clients reach driftlabd at driftlab.driftlab.svc:50051 (gRPC over TLS, bearer tokens); the
# server certificate names it (docs/deploy.md, "TLS").
apiVersion: v1
kind: Service
metadata:
  name: driftlab
  labels:
    app.kubernetes.io/name: driftlab
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: driftlab
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
---
# The StatefulSet's governing (headless) Service: a stable name for its one pod.
apiVersion: v1
kind: Service
metadata:
  name: driftlab-pods
  labels:
    app.kubernetes.io/name: driftlab
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: driftlab
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
