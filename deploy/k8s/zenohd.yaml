# The zenohd router every dynav pod joins as a Zenoh client (DESIGN §8): ConfigMap (its config),
# Deployment, and the Service the clients connect to
# (`--mode client --connect tcp/zenohd.dynav.svc.cluster.local:7447`).
apiVersion: v1
kind: ConfigMap
metadata:
  name: zenohd-config
  namespace: dynav
  labels:
    app.kubernetes.io/name: zenohd
    app.kubernetes.io/component: router
    app.kubernetes.io/part-of: dynav
data:
  # deploy/zenoh/router.json5, except that the router listens on every address of its pod (the
  # pod's own network namespace, reached only through the Service below) instead of loopback.
  # Scouting and gossip stay off: clients name the router explicitly and peers are not used.
  # tests/tests/deploy.rs holds the two configs equal apart from the listen endpoint.
  router.json5: |
    {
      mode: "router",
      listen: { endpoints: ["tcp/0.0.0.0:7447"] },
      scouting: {
        multicast: { enabled: false },
        gossip: { enabled: false },
      },
      timestamping: { enabled: { router: true, peer: false, client: false } },
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenohd
  namespace: dynav
  labels:
    app.kubernetes.io/name: zenohd
    app.kubernetes.io/component: router
    app.kubernetes.io/part-of: dynav
spec:
  # One router. Routers here are not meshed (no gossip, no router-to-router connect), so two at a
  # time would split the clients between them: Recreate replaces it with a short outage instead
  # (the clients reconnect) rather than a rolling update that runs two side by side.
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/component: router
      app.kubernetes.io/part-of: dynav
  template:
    metadata:
      labels:
        app.kubernetes.io/name: zenohd
        app.kubernetes.io/component: router
        app.kubernetes.io/part-of: dynav
    spec:
      automountServiceAccountToken: false
      # No ZENOHD_PORT=tcp://... style variables from the Services in the namespace.
      enableServiceLinks: false
      securityContext:
        seccompProfile:
          type: RuntimeDefault
      volumes:
        - name: config
          configMap:
            name: zenohd-config
      containers:
        - name: zenohd
          # The zenohd of the zenoh version in Cargo.lock (1.10.2): same wire protocol.
          image: eclipse/zenoh:1.10.2
          imagePullPolicy: IfNotPresent
          # The image's entrypoint runs /zenohd with these arguments.
          args: ["--config", "/etc/zenoh/router.json5"]
          env:
            - name: RUST_LOG
              value: info
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          volumeMounts:
            - name: config
              mountPath: /etc/zenoh
              readOnly: true
          readinessProbe:
            tcpSocket:
              port: zenoh
            initialDelaySeconds: 2
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: zenoh
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 3
          resources:
            # Rollout chunks (~5 MB each: 16 envs x 64 steps) and act batches all pass through here.
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              cpu: "2"
              memory: 512Mi
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
---
apiVersion: v1
kind: Service
metadata:
  name: zenohd
  namespace: dynav
  labels:
    app.kubernetes.io/name: zenohd
    app.kubernetes.io/component: router
    app.kubernetes.io/part-of: dynav
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: router
    app.kubernetes.io/part-of: dynav
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
