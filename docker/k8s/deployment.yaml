apiVersion: apps/v1
kind: Deployment
metadata:
  name: depthprior
  labels:
    app.kubernetes.io/name: depthprior
spec:
  replicas: 2
  revisionHistoryLimit: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: depthprior
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: depthprior
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # > preStop (25 s) + drain delay (5 s) + shutdown timeout (20 s); see configmap.yaml.
      terminationGracePeriodSeconds: 60
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: depthprior
      containers:
        - name: depthprior
          image: depthprior
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          envFrom:
            - configMapRef:
                name: depthprior-config
          env:
            # One detection thread per whole CPU of the limit (divisor 1 rounds up). Without
            # it the default, available_parallelism(), would follow the CFS quota the same way.
            - name: DEPTHPRIOR_WORKERS
              valueFrom:
                resourceFieldRef:
                  containerName: depthprior
                  resource: limits.cpu
                  divisor: "1"
            # One admitted job per worker: a request that finds every worker busy waits at most
            # DEPTHPRIOR_QUEUE_WAIT_MS, then gets 503 + Retry-After and the client or balancer
            # retries another pod. The default (2 x workers) queues one job behind each
            # running one; on a CPU-starved node that queue turned into 504s (docs/service.md,
            # load test).
            - name: DEPTHPRIOR_MAX_INFLIGHT
              valueFrom:
                resourceFieldRef:
                  containerName: depthprior
                  resource: limits.cpu
                  divisor: "1"
          # Guaranteed QoS: requests == limits, whole CPUs (no CFS throttling surprises; the
          # worker count is an integer).
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 512Mi
          # Models load and warm up before the listener opens: nothing answers until then.
          startupProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          # Readiness: false before warm-up and as soon as SIGTERM arrives.
          readinessProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 1
            successThreshold: 1
          # Liveness is answered on the async side, never queued behind detections, so a
          # saturated pod is not restarted; generous thresholds all the same.
          livenessProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
            preStop:
              exec:
                # Keep serving while the endpoint is removed from every Service / ingress;
                # longer than the longest request (20 s). On Kubernetes >= 1.30 the
                # `sleep: {seconds: 25}` action does the same without a binary.
                command: ["/bin/sleep", "25"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          # No volume: the server writes nothing to disk. To replace the baked-in models,
          # mount a volume (e.g. a ConfigMap or PVC) at /models and POST /v1/models/reload.
