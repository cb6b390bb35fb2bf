---
# driftlabd in Kubernetes: one pod, its SQLite database on a persistent volume.
#
# One replica, never more: the store is one SQLite file with one writer (the server process),
# and jobs, sessions and their event streams live in that process. A second replica would have a
# database of its own (each pod gets its own volume) and so other jobs and runs; two processes on
# one shared volume would corrupt it or fail on its locks (SQLite's locking does not hold on
# network file systems). The StatefulSet stops the old pod before it starts the new one, so the
# volume (ReadWriteOnce) never has two writers, also during an upgrade.
#
# Secrets (created by hand or by cert-manager, docs/deploy.md, "Kubernetes"):
#   driftlab-tls     tls.crt, tls.key, ca.crt   the server certificate for driftlab.driftlab.svc
#   driftlab-tokens  tokens                     one `name token scope` a line
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: driftlab
  labels:
    app.kubernetes.io/name: driftlab
spec:
  replicas: 1
  serviceName: driftlab-pods
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: driftlab
  template:
    metadata:
      labels:
        app.kubernetes.io/name: driftlab
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      # Above --grace (10 s): SIGTERM lets running jobs stop or checkpoint first.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: driftlabd
          image: registry.example.org/driftlab:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is driftlabd serve --db /var/lib/driftlab/driftlab.db.
          args:
            - --listen
            - 0.0.0.0:50051
            - --tls-cert
            - /etc/driftlab/tls/tls.crt
            - --tls-key
            - /etc/driftlab/tls/tls.key
            - --auth-tokens
            - /etc/driftlab/tokens/tokens
            - --workers
            - "1"
            - --step-threads
            - "1"
            - --grace
            - "10"
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            # For the health check (below): the CA and the name the certificate holds.
            - name: DRIFTLAB_CA
              value: /etc/driftlab/tls/ca.crt
            - name: DRIFTLAB_TLS_SERVER_NAME
              value: driftlab.driftlab.svc
            - name: TMPDIR
              value: /tmp
          # The probes call grpc.health.v1.Health/Check over TLS with the image's health check.
          # Kubernetes' own gRPC probe (grpc: {port: 50051}) speaks plaintext only and cannot
          # check a TLS server; use it instead only where driftlabd serves plaintext (--insecure,
          # behind a mesh that adds mTLS).
          startupProbe:
            exec:
              command: [/usr/lib/driftlab/healthcheck, --server, "127.0.0.1:50051", --timeout, "2"]
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 30
          readinessProbe:
            exec:
              command: [/usr/lib/driftlab/healthcheck, --server, "127.0.0.1:50051", --timeout, "2"]
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          livenessProbe:
            exec:
              command: [/usr/lib/driftlab/healthcheck, --server, "127.0.0.1:50051", --timeout, "5"]
            periodSeconds: 20
            timeoutSeconds: 6
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: [ALL]
            seccompProfile:
              type: RuntimeDefault
          volumeMounts:
            - name: data
              mountPath: /var/lib/driftlab
            - name: tls
              mountPath: /etc/driftlab/tls
              readOnly: true
            - name: tokens
              mountPath: /etc/driftlab/tokens
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tls
          secret:
            secretName: driftlab-tls
            defaultMode: 0440
        - name: tokens
          secret:
            secretName: driftlab-tokens
            defaultMode: 0440
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: driftlab
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
