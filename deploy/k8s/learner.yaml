# The learner of a distributed training run (`dynav train learner`): PPO on the rollout workers'
# chunks, with the run's policy server in the same process (see policy-server.yaml for why it is
# not a Deployment of its own). Its run directory — config.toml, sim.toml, checkpoint.bin,
# policy.onnx, log.jsonl, curve.svg — lives on the PersistentVolumeClaim below, at
# /var/lib/dynav/runs/k8s.
apiVersion: v1
kind: ConfigMap
metadata:
  name: dynav-learner-config
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: dynav
data:
  # The run's training config (`--config`). Keys left out take the embedded defaults
  # (services/learner/config/train.toml). It is read when the run starts; a resumed run keeps
  # the config saved in its checkpoint, so a change here needs a new run directory.
  train.toml: |
    [run]
    name = "k8s"
    # Not "dynav-default": that name is the flight policy server's (policy-server.yaml), which
    # must neither answer the workers nor swap in training versions.
    policy = "dynav-train"
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: dynav-learner-runs
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: dynav
spec:
  # One writer: the single learner pod. The cluster's default StorageClass provisions it.
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      # A tiny/small-preset run writes a few MB (checkpoints of ~0.3-5 MB, a log of ~0.3 MB per
      # 8M steps); room for many runs.
      storage: 2Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dynav-learner
  namespace: dynav
  labels:
    app.kubernetes.io/name: dynav
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: dynav
spec:
  # Exactly one learner per run directory: Recreate stops the old pod (which checkpoints on
  # SIGTERM) before the new one starts and resumes from that checkpoint.
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/component: learner
      app.kubernetes.io/part-of: dynav
  template:
    metadata:
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
      labels:
        app.kubernetes.io/name: dynav
        app.kubernetes.io/component: learner
        app.kubernetes.io/part-of: dynav
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      # SIGTERM checkpoints and stops (model export, checkpoint write, a running evaluation
      # stopped): give it time before the SIGKILL.
      terminationGracePeriodSeconds: 120
      securityContext:
        # The volume's files belong to group 10001, so user 10001 may write the run directory.
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: dynav-learner-runs
        - name: config
          configMap:
            name: dynav-learner-config
        - name: tls
          # Its certificate (cert-manager's CSI driver, deploy/README.md "TLS inside the cluster"): CN
          # learner, its identity in deploy/k8s/acl.toml (the learner, and the server of dynav-train).
          csi:
            driver: csi.cert-manager.io
            readOnly: true
            volumeAttributes:
              csi.cert-manager.io/issuer-name: dynav-ca
              csi.cert-manager.io/issuer-kind: Issuer
              csi.cert-manager.io/common-name: "learner"
              csi.cert-manager.io/key-usages: "digital signature,server auth,client auth"
              csi.cert-manager.io/fs-group: "10001"
      containers:
        - name: learner
          image: dynav:0.1.0
          imagePullPolicy: IfNotPresent
          # A new run the first time, `--resume` once the run directory holds a checkpoint (after
          # a restart, a rescheduled pod or a rollout): the learner refuses a run directory with
          # a checkpoint without --resume, and --resume without one. `exec` leaves dynav as PID 1,
          # so SIGTERM reaches it. When the run's step budget is spent the learner exits 0; the
          # Deployment then starts it again, it resumes, finds the budget spent, checkpoints and
          # exits again: scale it (and the workers) to 0 to end a run (deploy/README.md).
          command: ["/bin/sh", "-c"]
          args:
            - |
              resume=""
              if [ -f "$DYNAV_RUN_DIR/checkpoint.bin" ]; then resume="--resume"; fi
              exec dynav train learner --config /etc/dynav/train.toml --run-dir "$DYNAV_RUN_DIR" $resume --mode client --connect tls/zenohd.dynav.svc.cluster.local:7447 --tls-ca /etc/dynav-tls/ca.crt --tls-cert /etc/dynav-tls/tls.crt --tls-key /etc/dynav-tls/tls.key --metrics 0.0.0.0:9464
          env:
            - name: DYNAV_RUN_DIR
              value: /var/lib/dynav/runs/k8s
            - name: RUST_LOG
              value: info,zenoh=warn
          volumeMounts:
            - name: runs
              mountPath: /var/lib/dynav/runs
            - name: config
              mountPath: /etc/dynav
              readOnly: true
            - name: tls
              mountPath: /etc/dynav-tls
              readOnly: true
          # /healthz of --metrics: 200 while the service works, 503 and the reason otherwise
          # (503 once no update has finished for 600 s; a restarted learner resumes from its checkpoint). Readiness gates the pod on it; liveness restarts a pod that stays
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
            periodSeconds: 60
            failureThreshold: 5
          resources:
            # PPO updates on burn's CPU backend (threads = the CPU limit), the policy server's
            # inference for every worker, periodic evaluation.
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            # It writes only its run directory, on the volume.
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
