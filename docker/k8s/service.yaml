apiVersion: v1
kind: Service
metadata:
  name: depthprior
  labels:
    app.kubernetes.io/name: depthprior
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: depthprior
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
