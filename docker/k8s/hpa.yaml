# Scale on CPU: detection is CPU-bound (one request keeps a worker thread busy), so CPU
# utilisation of the limit tracks load. To scale on the in-flight gauge instead, see
# examples/hpa-inflight.yaml (needs prometheus-adapter).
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
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
