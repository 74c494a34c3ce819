# ClusterIP Service in front of every ready ssao-service pod (CPU and, where deployed, GPU variant).
# kube-proxy spreads connections without regard to the mesh; for mesh affinity put an ingress that hashes on
# the X-SSAO-Mesh-Id header in front (docs/deployment.md), or an in-cluster nginx with
# deploy/nginx/ssao-upstream.conf pointed at the headless Service below (its DNS name answers every pod).
apiVersion: v1
kind: Service
metadata:
  name: ssao-service
  labels:
    app.kubernetes.io/name: ssao-service
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: ssao-service
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  name: ssao-service-headless
  labels:
    app.kubernetes.io/name: ssao-service
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: ssao-service
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
