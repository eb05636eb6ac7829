# Rollout workers (`dynav train worker`): each steps its vectorised envs, asks the learner's
# policy server for every action and sends its chunks to the learner. A StatefulSet (with the
# headless Service it names) and a HorizontalPodAutoscaler.
#
# Why a StatefulSet and not a Deployment: a worker's --seed seeds its envs' episodes and the
# sampling of its actions. Workers with one seed would play the same episodes with the same
# action noise and send the learner near-copies of the same chunks (which it cannot tell apart),
# so each needs its own seed, and --seed is a number. A Deployment's pods have random names and
# no number; a StatefulSet's pods are numbered 0..replicas-1, never two with one number, and
# Kubernetes (>= 1.28) labels each pod with its number (apps.kubernetes.io/pod-index), which the
# downward API passes in as WORKER_INDEX: worker i runs with --seed i and --name dynav-worker-i.
# A worker that restarts keeps its number and seed, so it plays its episodes from the start
# again, with the current policy. To give a new run other seeds, set spec.ordinals.start (the
# first number) to, e.g., 100.
apiVersion: v1
kind: Service
metadata:
  name: dynav-worker
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: rollout-worker
    app.kubernetes.io/part-of: dynav
spec:
  # The governing Service a StatefulSet names. Workers listen on nothing, so it has no ports and
  # no cluster IP; it only gives each worker a DNS name.
  clusterIP: None
  selector:
    app.kubernetes.io/component: rollout-worker
    app.kubernetes.io/part-of: dynav
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: dynav-worker
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: rollout-worker
    app.kubernetes.io/part-of: dynav
spec:
  serviceName: dynav-worker
  # The HorizontalPodAutoscaler below owns the count once it runs (from 4 up).
  replicas: 4
  # Workers are independent: start and stop them all at once, not one after another.
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/component: rollout-worker
      app.kubernetes.io/part-of: dynav
  template:
    metadata:
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
      labels:
        app.kubernetes.io/name: dynav
        app.kubernetes.io/component: rollout-worker
        app.kubernetes.io/part-of: dynav
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        seccompProfile:
          type: RuntimeDefault
      volumes:
        - name: tls
          # Its certificate (cert-manager's CSI driver, deploy/README.md "TLS inside the cluster"), one
          # per pod: CN = the pod's name (dynav-worker-N) = its --name, its identity in
          # deploy/k8s/acl.toml, which lets it publish its own rollout key only.
          csi:
            driver: csi.cert-manager.io
            readOnly: true
            volumeAttributes:
              csi.cert-manager.io/issuer-name: dynav-ca
              csi.cert-manager.io/issuer-kind: Issuer
              csi.cert-manager.io/common-name: "${POD_NAME}"
              csi.cert-manager.io/key-usages: "digital signature,server auth,client auth"
              csi.cert-manager.io/fs-group: "10001"
      containers:
        - name: worker
          image: dynav:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["dynav"]
          # --policy: the learner's policy ([run] policy of learner.yaml's train.toml).
          # --chunks-per-version 3: flow control, the workers together fill one learner buffer
          # per policy version and then wait for the next, as `dynav train` does in one process:
          # ceil(buffer / (envs x time_horizon x workers)) = ceil(10240 / (16 x 64 x 4)) = 3.
          # tests/tests/deploy.rs holds these to learner.yaml's config and to replicas.
          args:
            - train
            - worker
            - --name
            - $(POD_NAME)
            - --seed
            - $(WORKER_INDEX)
            - --policy
            - dynav-train
            - --scenario
            - train
            - --envs
            - "16"
            - --env-threads
            - "1"
            - --chunks-per-version
            - "3"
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
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: WORKER_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
            - name: RUST_LOG
              value: info,zenoh=warn
          # /healthz of --metrics: 200 while the service works, 503 and the reason otherwise
          # (503 once the worker has sent no chunk for 120 s, i.e. it waits on a learner that is gone). Readiness gates the pod on it; liveness restarts a pod that stays
          # unhealthy for failureThreshold x periodSeconds.
          ports:
            - name: metrics
              containerPort: 9464
              protocol: TCP
          readinessProbe:
            httpGet:
              path: /healthz
              port: metrics
            initialDelaySeconds: 5
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: metrics
            initialDelaySeconds: 30
            periodSeconds: 30
            failureThreshold: 6
          resources:
            # One thread steps the 16 envs; the runtime's two threads carry the bus traffic.
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
---
# Workers are CPU-bound and stateless (a new one just starts new episodes), so CPU is the signal:
# a worker that is busy all the time means the learner takes chunks as fast as they come and more
# workers shorten each update's wait; workers that idle are waiting on the learner (flow control
# above), so more of them would only add chunks the learner drops as stale. Needs the cluster's
# metrics-server. Note that --chunks-per-version is fixed per worker: far above 4 workers each
# update collects more than one buffer, and the surplus goes into the next one or is dropped.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dynav-worker
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: rollout-worker
    app.kubernetes.io/part-of: dynav
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: StatefulSet
    name: dynav-worker
  minReplicas: 4
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 80
  behavior:
    scaleDown:
      # A worker that goes away takes its unsent chunk with it: scale down slowly.
      stabilizationWindowSeconds: 600
