# The namespace every dynav object lives in. Pod Security Admission enforces the "restricted"
# profile: every pod below runs as user 10001, without privilege escalation, with all
# capabilities dropped and the runtime's default seccomp profile.
apiVersion: v1
kind: Namespace
metadata:
  name: dynav
  labels:
    app.kubernetes.io/part-of: dynav
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: latest
    pod-security.kubernetes.io/warn: restricted
    pod-security.kubernetes.io/warn-version: latest
