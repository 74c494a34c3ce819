# kubectl apply -k deploy/k8s      CPU deployment, Services, HPA.
# GPU nodes: also kubectl apply -f deploy/k8s/deployment-gpu.yaml (kept out so a cluster without GPUs has
# no pod stuck in Pending).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - hpa.yaml
images:
  - name: ssao-service
    newTag: 0.1.0
