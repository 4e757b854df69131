# Server settings (every `serve` flag has a DEPTHPRIOR_* mirror; docs/service.md, "Configuration").
# DEPTHPRIOR_WORKERS and DEPTHPRIOR_MAX_INFLIGHT are not here: the Deployment sets both from
# limits.cpu (downward API).
apiVersion: v1
kind: ConfigMap
metadata:
  name: depthprior-config
  labels:
    app.kubernetes.io/name: depthprior
data:
  DEPTHPRIOR_ADDR: "0.0.0.0:8080"
  DEPTHPRIOR_MODELS: "/models"
  DEPTHPRIOR_LOG_FORMAT: "json"
  # The longest request is bounded by these two: 10 s to receive the body, then 10 s of
  # queue + detection (a client may ask for a longer `timeout_ms`; the shutdown timeout
  # below still bounds it at termination).
  DEPTHPRIOR_BODY_TIMEOUT_MS: "10000"
  DEPTHPRIOR_REQUEST_TIMEOUT_MS: "10000"
  # Termination: preStop sleeps 25 s (> the 20 s longest request) while the endpoint is
  # removed; then SIGTERM -> readiness false for 5 s -> listener closed -> in-flight requests
  # get up to 20 s. 25 + 5 + 20 = 50 s < terminationGracePeriodSeconds (60).
  DEPTHPRIOR_DRAIN_DELAY_MS: "5000"
  DEPTHPRIOR_SHUTDOWN_TIMEOUT_MS: "20000"
  # Shed load early (503 + Retry-After) instead of queueing: the balancer retries elsewhere.
  DEPTHPRIOR_QUEUE_WAIT_MS: "100"
