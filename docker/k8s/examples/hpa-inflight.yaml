# Alternative to ../hpa.yaml: scale on requests in flight per pod instead of CPU.
# Not part of the kustomization; CI validates it like the rest.
#
# The server exports the gauge `depthprior_in_flight_requests` (requests being handled,
# src/server/metrics.rs) on GET /metrics. prometheus-adapter turns it into a custom metric of
# the pods API with a rule such as (adapter config, `rules:` section):
#
#   rules:
#     - seriesQuery: 'depthprior_in_flight_requests{namespace!="",pod!=""}'
#       resources:
#         overrides:
#           namespace: {resource: "namespace"}
#           pod: {resource: "pod"}
#       name:
#         matches: "^depthprior_in_flight_requests$"
#         as: "depthprior_in_flight_requests"
#       metricsQuery: 'avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
#
# Check it with `kubectl get --raw
# "/apis/custom.metrics.k8s.io/v1beta1/namespaces/NS/pods/*/depthprior_in_flight_requests"`.
# Target: the Deployment admits one detection per worker (DEPTHPRIOR_WORKERS =
# DEPTHPRIOR_MAX_INFLIGHT = limits.cpu = 2) and sheds the rest with 503 + Retry-After, so
# scale out before the pods are full: 1.5 requests in flight per pod on average (75 %).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: depthprior
  labels:
    app.kubernetes.io/name: depthprior
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: depthprior
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: depthprior_in_flight_requests
        target:
          type: AverageValue
          averageValue: 1500m
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
