# The Zenoh router every dynav pod joins as a Zenoh client (DESIGN §8): ConfigMap (its config),
# Deployment, and the Service the clients connect to
# (`--mode client --connect tls/zenohd.dynav.svc.cluster.local:7447` and the pod's certificate). The router is
# `dynav-router` from the dynav image, not eclipse/zenoh's zenohd: the same zenoh 1.10.2 and
# config file, built with dynav's TLS fix (vendor/zenoh-link-tls/PATCHED.md), and with the
# metrics and health endpoint of every dynav service. The objects keep the name zenohd.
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
  # deploy/zenoh/router-tls.json5 in the cluster: TLS only, mutual authentication, listening on
  # every address of its pod (reached only through the Service below), its certificate and the CA
  # from the pod's cert-manager CSI volume (/etc/dynav-tls), and the access control of
  # deploy/k8s/acl.toml (the pods' identities) instead of deploy/zenoh/acl.toml's. Scouting and
  # gossip stay off: clients name the router explicitly and peers are not used.
  # tests/tests/deploy.rs holds it equal to router-tls.json5 apart from those three.
  router.json5: |
    {
      mode: "router",
      listen: { endpoints: ["tls/0.0.0.0:7447"] },
      scouting: {
        multicast: { enabled: false },
        gossip: { enabled: false },
      },
      timestamping: { enabled: { router: true, peer: false, client: false } },
      transport: {
        link: {
          tls: {
            root_ca_certificate: "/etc/dynav-tls/ca.crt",
            listen_certificate: "/etc/dynav-tls/tls.crt",
            listen_private_key: "/etc/dynav-tls/tls.key",
            enable_mtls: true,
            verify_name_on_connect: true,
            close_link_on_expiration: true,
          },
        },
      },
      access_control: {
        "enabled": true,
        "default_permission": "deny",
        "rules": [
          {"flows":["ingress"],"id":"subscribe","key_exprs":["dynav/**"],"messages":["declare_subscriber"],"permission":"allow"},
          {"flows":["egress"],"id":"receive","key_exprs":["dynav/**"],"messages":["put","declare_subscriber","declare_queryable"],"permission":"allow"},
          {"flows":["ingress"],"id":"query-policies","key_exprs":["dynav/policy/*/act","dynav/policy/*/info"],"messages":["query"],"permission":"allow"},
          {"flows":["egress"],"id":"receive-policy-replies","key_exprs":["dynav/policy/*/act","dynav/policy/*/info"],"messages":["reply"],"permission":"allow"},
          {"flows":["ingress"],"id":"serve-policies","key_exprs":["dynav/policy/*/act","dynav/policy/*/info"],"messages":["declare_queryable","reply"],"permission":"allow"},
          {"flows":["egress"],"id":"receive-policy-queries","key_exprs":["dynav/policy/*/act","dynav/policy/*/info"],"messages":["query"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-policy-status","key_exprs":["dynav/policy/*/status","dynav/policy/*/exchange"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-policy-updates","key_exprs":["dynav/policy/*/update","dynav/train/stats"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-0","key_exprs":["dynav/train/rollout/dynav-worker-0"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-1","key_exprs":["dynav/train/rollout/dynav-worker-1"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-2","key_exprs":["dynav/train/rollout/dynav-worker-2"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-3","key_exprs":["dynav/train/rollout/dynav-worker-3"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-4","key_exprs":["dynav/train/rollout/dynav-worker-4"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-5","key_exprs":["dynav/train/rollout/dynav-worker-5"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-6","key_exprs":["dynav/train/rollout/dynav-worker-6"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-7","key_exprs":["dynav/train/rollout/dynav-worker-7"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-8","key_exprs":["dynav/train/rollout/dynav-worker-8"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-9","key_exprs":["dynav/train/rollout/dynav-worker-9"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-10","key_exprs":["dynav/train/rollout/dynav-worker-10"],"messages":["put"],"permission":"allow"},
          {"flows":["ingress"],"id":"publish-rollout-dynav-worker-11","key_exprs":["dynav/train/rollout/dynav-worker-11"],"messages":["put"],"permission":"allow"},
        ],
        "subjects": [
          {"cert_common_names":["policy-server","learner"],"id":"policy-servers"},
          {"cert_common_names":["learner"],"id":"learners"},
          {"cert_common_names":["dynav-worker-0"],"id":"worker-dynav-worker-0"},
          {"cert_common_names":["dynav-worker-1"],"id":"worker-dynav-worker-1"},
          {"cert_common_names":["dynav-worker-2"],"id":"worker-dynav-worker-2"},
          {"cert_common_names":["dynav-worker-3"],"id":"worker-dynav-worker-3"},
          {"cert_common_names":["dynav-worker-4"],"id":"worker-dynav-worker-4"},
          {"cert_common_names":["dynav-worker-5"],"id":"worker-dynav-worker-5"},
          {"cert_common_names":["dynav-worker-6"],"id":"worker-dynav-worker-6"},
          {"cert_common_names":["dynav-worker-7"],"id":"worker-dynav-worker-7"},
          {"cert_common_names":["dynav-worker-8"],"id":"worker-dynav-worker-8"},
          {"cert_common_names":["dynav-worker-9"],"id":"worker-dynav-worker-9"},
          {"cert_common_names":["dynav-worker-10"],"id":"worker-dynav-worker-10"},
          {"cert_common_names":["dynav-worker-11"],"id":"worker-dynav-worker-11"},
          {"cert_common_names":["eval"],"id":"policy-clients"},
          {"cert_common_names":["recorder"],"id":"observers"},
        ],
        "policies": [
          {"id":"read","rules":["subscribe","receive"],"subjects":["policy-servers","learners","worker-dynav-worker-0","worker-dynav-worker-1","worker-dynav-worker-2","worker-dynav-worker-3","worker-dynav-worker-4","worker-dynav-worker-5","worker-dynav-worker-6","worker-dynav-worker-7","worker-dynav-worker-8","worker-dynav-worker-9","worker-dynav-worker-10","worker-dynav-worker-11","policy-clients","observers"]},
          {"id":"serve","rules":["serve-policies","receive-policy-queries","publish-policy-status"],"subjects":["policy-servers"]},
          {"id":"learn","rules":["publish-policy-updates"],"subjects":["learners"]},
          {"id":"worker-dynav-worker-0","rules":["publish-rollout-dynav-worker-0"],"subjects":["worker-dynav-worker-0"]},
          {"id":"worker-dynav-worker-1","rules":["publish-rollout-dynav-worker-1"],"subjects":["worker-dynav-worker-1"]},
          {"id":"worker-dynav-worker-2","rules":["publish-rollout-dynav-worker-2"],"subjects":["worker-dynav-worker-2"]},
          {"id":"worker-dynav-worker-3","rules":["publish-rollout-dynav-worker-3"],"subjects":["worker-dynav-worker-3"]},
          {"id":"worker-dynav-worker-4","rules":["publish-rollout-dynav-worker-4"],"subjects":["worker-dynav-worker-4"]},
          {"id":"worker-dynav-worker-5","rules":["publish-rollout-dynav-worker-5"],"subjects":["worker-dynav-worker-5"]},
          {"id":"worker-dynav-worker-6","rules":["publish-rollout-dynav-worker-6"],"subjects":["worker-dynav-worker-6"]},
          {"id":"worker-dynav-worker-7","rules":["publish-rollout-dynav-worker-7"],"subjects":["worker-dynav-worker-7"]},
          {"id":"worker-dynav-worker-8","rules":["publish-rollout-dynav-worker-8"],"subjects":["worker-dynav-worker-8"]},
          {"id":"worker-dynav-worker-9","rules":["publish-rollout-dynav-worker-9"],"subjects":["worker-dynav-worker-9"]},
          {"id":"worker-dynav-worker-10","rules":["publish-rollout-dynav-worker-10"],"subjects":["worker-dynav-worker-10"]},
          {"id":"worker-dynav-worker-11","rules":["publish-rollout-dynav-worker-11"],"subjects":["worker-dynav-worker-11"]},
          {"id":"query","rules":["query-policies","receive-policy-replies"],"subjects":["learners","worker-dynav-worker-0","worker-dynav-worker-1","worker-dynav-worker-2","worker-dynav-worker-3","worker-dynav-worker-4","worker-dynav-worker-5","worker-dynav-worker-6","worker-dynav-worker-7","worker-dynav-worker-8","worker-dynav-worker-9","worker-dynav-worker-10","worker-dynav-worker-11","policy-clients"]},
        ],
      }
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
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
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
        - name: tls
          # The router's certificate, issued by cert-manager's CSI driver when the pod starts and renewed
          # before it expires (deploy/README.md "TLS inside the cluster"): CN router, and the Service's
          # name, which the clients check against their --connect host.
          csi:
            driver: csi.cert-manager.io
            readOnly: true
            volumeAttributes:
              csi.cert-manager.io/issuer-name: dynav-ca
              csi.cert-manager.io/issuer-kind: Issuer
              csi.cert-manager.io/common-name: "router"
              csi.cert-manager.io/dns-names: zenohd.dynav.svc.cluster.local
              csi.cert-manager.io/key-usages: "digital signature,server auth,client auth"
              csi.cert-manager.io/fs-group: "10001"
      containers:
        - name: zenohd
          image: dynav:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["dynav-router"]
          args: ["--config", "/etc/zenoh/router.json5", "--metrics", "0.0.0.0:9464"]
          env:
            - name: RUST_LOG
              value: info
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
            - name: metrics
              containerPort: 9464
              protocol: TCP
          volumeMounts:
            - name: config
              mountPath: /etc/zenoh
              readOnly: true
            - name: tls
              mountPath: /etc/dynav-tls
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
