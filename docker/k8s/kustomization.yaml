# depthprior on Kubernetes.
#
#   kubectl apply -k docker/k8s            # or: kubectl kustomize docker/k8s | kubectl apply -f -
#
# Set your image with `images:` below (or `kustomize edit set image depthprior=REGISTRY/depthprior:TAG`).
# CI renders this file with .ci/kustomize_render.py (resources + labels + images, the only
# fields used here) and validates the result with `kubernetes-validate --strict`.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
labels:
  - pairs:
      app.kubernetes.io/part-of: depthprior
    includeSelectors: false
images:
  - name: depthprior
    newName: depthprior
    newTag: 0.1.0
