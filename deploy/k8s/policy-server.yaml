# The policy server for flight: the trained default policy (models/dynav-default, baked into the
# image) served as `dynav-default`, the name the bridge asks for by default, to whatever flies
# through the router as a client: `dynav sim --policy dynav-default` agents in the cluster,
# bridges, and drones over Wi-Fi once the router may be reached from outside (issue 14 item 5).
#
# It is not the training run's server. That one must hold the learner's current version at every
# moment, and the learner publishes each new model once: a server that restarted would reload
# policy.onnx, which the learner rewrites only at checkpoints, answer the workers with a version
# the learner drops as stale, and so no buffer would fill and no update come again. So the
# learner serves its own policy, `dynav-train`, in its own process (learner.yaml), and this
# server never takes the training run's updates: it serves no `dynav-train`, and it ignores
# updates for names it does not serve.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dynav-policy-server
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: policy-server
    app.kubernetes.io/part-of: dynav
spec:
  # One server per policy name: two would both answer dynav/policy/dynav-default/act.
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/component: policy-server
      app.kubernetes.io/part-of: dynav
  template:
    metadata:
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
      labels:
        app.kubernetes.io/name: dynav
        app.kubernetes.io/component: policy-server
        app.kubernetes.io/part-of: dynav
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        seccompProfile:
          type: RuntimeDefault
      volumes:
        - name: tls
          # Its certificate (cert-manager's CSI driver, deploy/README.md "TLS inside the cluster"): CN
          # policy-server, its identity in deploy/k8s/acl.toml.
          csi:
            driver: csi.cert-manager.io
            readOnly: true
            volumeAttributes:
              csi.cert-manager.io/issuer-name: dynav-ca
              csi.cert-manager.io/issuer-kind: Issuer
              csi.cert-manager.io/common-name: "policy-server"
              csi.cert-manager.io/key-usages: "digital signature,server auth,client auth"
              csi.cert-manager.io/fs-group: "10001"
      containers:
        - name: policy-server
          image: dynav:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["dynav"]
          # --no-watch: the model file is part of the image and never changes. ONNX Runtime is
          # the image's (ORT_DYLIB_PATH), so nothing is fetched at start.
          args:
            - serve
            - --model
            - /usr/local/share/dynav/models/dynav-default.onnx
            - --name
            - dynav-default
            - --no-watch
            - --intra-threads
            - "1"
            - --mode
            - client
            - --connect
            - tls/zenohd.dynav.svc.cluster.local:7447
            - --tls-ca
            - /etc/dynav-tls/ca.crt
            - --tls-cert
            - /etc/dynav-tls/tls.crt
            - --tls-key
            - /etc/dynav-tls/tls.key
            - --metrics
            - 0.0.0.0:9464
          volumeMounts:
            - name: tls
              mountPath: /etc/dynav-tls
              readOnly: true
          env:
            - name: RUST_LOG
              value: info,zenoh=warn
          # /healthz of --metrics: 200 while the service works, 503 and the reason otherwise
          # (serving once the model is loaded, 503 while loading and after a stop). Readiness gates the pod on it; liveness restarts a pod that stays
          # unhealthy for failureThreshold x periodSeconds.
          ports:
            - name: metrics
              containerPort: 9464
              protocol: TCP
          readinessProbe:
            httpGet:
              path: /healthz
              port: metrics
            initialDelaySeconds: 2
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: metrics
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
