# ssao-service on an NVIDIA GPU: the gpu image target (libglvnd + NVIDIA's EGL vendor file). The NVIDIA
# device plugin (or GPU operator) must run on the node; NVIDIA_DRIVER_CAPABILITIES has to include "graphics"
# for the driver's EGL libraries to be mounted. GET /readyz names the renderer: "llvmpipe" there means the
# pod did not get the GPU's EGL and fell back to Mesa. Not in kustomization.yaml: apply it on a cluster
# with GPU nodes (kubectl apply -f deploy/k8s/deployment-gpu.yaml).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ssao-service-gpu
  labels:
    app.kubernetes.io/name: ssao-service
    app.kubernetes.io/component: renderer
    ssao-service/variant: gpu
spec:
  replicas: 1
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: ssao-service
      ssao-service/variant: gpu
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ssao-service
        app.kubernetes.io/component: renderer
        ssao-service/variant: gpu
    spec:
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: ssao
          image: ssao-service:0.1.0-gpu
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: SSAO_HOST
              value: "0.0.0.0"
            - name: SSAO_PORT
              value: "8000"
            # One EGL context per worker on the one GPU.
            - name: SSAO_WORKERS
              value: "4"
            - name: SSAO_QUEUE_SIZE
              value: "32"
            - name: SSAO_REQUEST_TIMEOUT_S
              value: "60"
            - name: SSAO_MAX_UPLOAD_BYTES
              value: "67108864"
            - name: SSAO_MESH_CACHE_BYTES
              value: "2147483648"
            - name: SSAO_LOG_JSON
              value: "true"
            - name: SSAO_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: ssao-api-keys
                  key: api-keys
                  optional: true
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: graphics,compute,utility
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 8Gi
              nvidia.com/gpu: 1
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # The one writable folder: uploads, Mesa's shader cache and Numba's compiled kernels (the image's
            # MESA_SHADER_CACHE_DIR and NUMBA_CACHE_DIR).
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 2Gi
