apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: depthprior
  labels:
    app.kubernetes.io/name: depthprior
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: depthprior
