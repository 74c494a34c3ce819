# Scale the CPU deployment on CPU use: a render keeps its pod's llvmpipe threads busy, so CPU tracks load.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: ssao-service
  labels:
    app.kubernetes.io/name: ssao-service
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: ssao-service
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
    scaleDown:
      # Each new pod starts with a cold mesh cache: do not shed pods on a short lull.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
