# The same image as a KServe custom predictor (serving.kserve.io CRD: not validated by CI's
# kubernetes-validate, which knows only built-in kinds; CI only parses it). KServe probes the
# v2 health routes, which the server answers like /health/live and /health/ready:
#   GET /v2/health/live   200 while the process serves
#   GET /v2/health/ready  200 after models are loaded and warmed up, 503 while shutting down
# Requests use the service's own API (POST /v1/detect, multipart image + depth), not the v2
# tensor inference protocol.
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: depthprior
spec:
  predictor:
    minReplicas: 1
    containers:
      - name: kserve-container
        image: depthprior:0.1.0
        args: ["serve"]
        ports:
          - containerPort: 8080
            protocol: TCP
        env:
          - name: DEPTHPRIOR_ADDR
            value: "0.0.0.0:8080"
          - name: DEPTHPRIOR_WORKERS
            valueFrom:
              resourceFieldRef:
                containerName: kserve-container
                resource: limits.cpu
                divisor: "1"
        resources:
          requests: {cpu: "2", memory: 512Mi}
          limits: {cpu: "2", memory: 512Mi}
        readinessProbe:
          httpGet: {path: /v2/health/ready, port: 8080}
          periodSeconds: 2
        livenessProbe:
          httpGet: {path: /v2/health/live, port: 8080}
          periodSeconds: 10
          failureThreshold: 6
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities: {drop: ["ALL"]}
