# usip on Kubernetes: `kubectl apply -k deploy/kubernetes` (or `kubectl kustomize` to render).
# No generators, patches or transformers: kustomize renders exactly these objects (sorted by
# kind), so CI can validate the plain concatenation of the files (tests/deploy_lint.rs).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
  - pvc.yaml
  - job.yaml
