apiVersion: apps/v1
kind: Deployment
metadata:
  name: usip
  labels:
    app.kubernetes.io/name: usip
spec:
  replicas: 2
  revisionHistoryLimit: 3
  # A new pod counts as available (and the next old one may go) only after 5 s ready: balancers
  # in front take it back in that time (HAProxy: rise 2 x inter 1 s; nginx: fail_timeout 2 s),
  # so a rollout never has two replicas out of rotation at once.
  minReadySeconds: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: usip
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: usip
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: "/metrics"
    spec:
      # preStop 10 s + USIP_DRAIN_TIMEOUT_S 30 s + 10 s to exit; past it the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 50
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: usip
          image: usip:0.1.0
          imagePullPolicy: IfNotPresent
          envFrom:
            - configMapRef:
                name: usip-serve
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: http
              containerPort: 8080
              protocol: TCP
          resources:
            # Capacity is planned per core (deploy/README.md); requests = limits avoids CPU throttling
            # surprises and gives the Guaranteed QoS class.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 1Gi
          # Model load and warm-up: up to 120 s before liveness starts to count.
          startupProbe:
            grpc:
              port: 50051
              service: usip.v1.KeypointDetector
            periodSeconds: 2
            failureThreshold: 60
          # A pod that stops answering (SIGSTOP in tests/load_balancer.rs) leaves the endpoints
          # after at most 2 failed probes 2 s apart, each allowed 1 s: about 5 s, against the
          # measured 2.2-3.2 s of HAProxy's checks and 2.6-3.0 s of nginx's read timeout in
          # front of the same replicas. Tighter would eject busy pods. Deletion needs no probe: the
          # endpoint goes at once and preStop covers its propagation.
          readinessProbe:
            grpc:
              port: 50051
              service: usip.v1.KeypointDetector
            periodSeconds: 2
            timeoutSeconds: 1
            failureThreshold: 2
          # The named service goes NOT_SERVING while draining; 4 x 15 s > the 30 s drain, so a
          # draining pod is never restarted by its own liveness probe.
          livenessProbe:
            grpc:
              port: 50051
              service: usip.v1.KeypointDetector
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 4
          lifecycle:
            # Keep serving while endpoints and DNS drop this pod, then SIGTERM starts the drain.
            preStop:
              exec:
                command: ["sleep", "10"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: usip
